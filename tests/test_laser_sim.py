"""The laser simulator respects walls (issue 20): the patrol plans its route on the map's
free space and the body never enters an obstacle, on the shipped map, a navigation2-style
map written here and the shared maps others made; off the map, the simulated scanner and
the sensor model take the same thing (unknown: nothing to hit; wall: the border)."""

import math
import shutil

import numpy as np
import pytest

from hal.sim.corridor_sim import CorridorSim, CorridorSimConfig, drive_command
from hal.sim.scanner_sim import ScannerConfig
from onboard.angles import wrap_one
from onboard.behaviour.grid_planner import patrol_bounds, patrol_route
from onboard.laser.config import ScanFilterConfig
from onboard.laser.occupancy_map import load_map
from onboard.laser.scan_localizer import ScanLocalizer
from onboard.logs.log_format import read_log
from tools.cli import main
from tools.common import shared_data

RADIUS = CorridorSimConfig().robot_radius
SHARED_MAPS = shared_data("maps")


def _pgm(path, image):
    """A binary PGM of uint8 `image` (H, W), its first row the map's top (as map_server reads it)."""
    h, w = image.shape
    path.write_bytes(b"P5\n%d %d\n255\n" % (w, h) + image.astype(np.uint8).tobytes())


def nav2_style_map(folder, off_map=None):
    """A 12 m x 8 m room in a navigation2-style map (trinary PGM, block YAML as map_saver
    writes it): walls on three sides, the fourth open to the image border (free space runs
    off the map), a row of pillars across the middle where a straight patrol would go."""
    img = np.full((160, 240), 254, np.uint8)  # 0.05 m cells: free
    img[:4, :] = img[-4:, :] = img[:, :4] = 0  # top, bottom and left walls; the right side open
    for cx in (60, 100, 140, 180):
        img[70:90, cx - 6:cx + 6] = 0  # 0.6 m pillars across the centre line
    img[20:40, 200:230] = 205  # an unknown patch (map_saver's grey)
    _pgm(folder / "pillars.pgm", img)
    extra = f"off_map: {off_map}\n" if off_map else ""
    (folder / "pillars.yaml").write_text(
        "image: pillars.pgm\nmode: trinary\nresolution: 0.050000\norigin:\n  - -6.0\n  - -4.0\n  - 0.0\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n" + extra)
    return folder / "pillars.yaml"


def _maps(tmp_path):
    out = {"corridor": "corridor", "nav2-style": nav2_style_map(tmp_path)}
    for name in ("turtlebot3_world", "depot", "levine"):
        if SHARED_MAPS is not None:
            for f in SHARED_MAPS.glob(f"{name}.*"):
                shutil.copy(f, tmp_path / f.name)  # the shared folder is read-only: the fields cache goes here
            out[name] = tmp_path / f"{name}.yaml"
    return out


def _points_on(route, step):
    """Points every `step` m along the route's segments (x, y) arrays."""
    xs, ys = [], []
    for (ax, ay), (bx, by) in zip(route, route[1:]):
        n = max(2, int(math.hypot(bx - ax, by - ay) / step) + 1)
        xs.append(np.linspace(ax, bx, n))
        ys.append(np.linspace(ay, by, n))
    return np.concatenate(xs), np.concatenate(ys)


@pytest.mark.parametrize("name", ["corridor", "nav2-style", "turtlebot3_world", "depot", "levine"])
def test_the_patrol_route_never_crosses_an_obstacle(tmp_path, name):
    maps = _maps(tmp_path)
    if name not in maps:
        pytest.skip("../shared/data/maps not present")
    grid = load_map(maps[name])
    route = patrol_route(grid, RADIUS)
    assert len(route) >= 3
    x, y = _points_on(route, grid.resolution / 2)
    r, c, inside = grid.cells(x, y)
    assert inside.all() and grid.standable(RADIUS)[r, c].all()  # every point of every leg: free, a body from a wall
    # where a scanner sees the map: not out in the 50 m of free space Levine's image runs on
    # past its walls (it sent the simulated robot beyond every beam's reach)
    assert float(grid.obstacle_distance[r, c].max()) < 8.0
    # and it patrols the place, not a pocket: from the largest free part, over half the long axis
    # (TurtleBot3 world: 59 %; 30 % when the route started in the pocket nearest one end)
    b, span = patrol_bounds(grid, RADIUS), np.ptp(np.array(route), axis=0).max()
    assert span >= 0.5 * max(b[1] - b[0], b[3] - b[2])


@pytest.mark.parametrize("name", ["nav2-style", "turtlebot3_world", "levine"])
def test_a_patrolling_robot_never_enters_an_obstacle(tmp_path, name):
    """The whole runtime on sim://?map=...: the task steers by the estimate, the body is the
    simulator's; no truth pose is within the body's radius of an obstacle or off the map."""
    maps = _maps(tmp_path)
    if name not in maps:
        pytest.skip("../shared/data/maps not present")
    robot = tmp_path / "robot.toml"
    robot.write_text("[scan]\nparticles = 2000\n")
    log = tmp_path / "run.log"
    assert main(["run", "--hal", f"sim://?map={maps[name]}&seed=3", "--config", str(robot), "--task", "patrol",
                 "--fast", "--quiet", "--telemetry", "none", "--record", str(log), "--seconds", "40"]) == 0
    records = list(read_log(log))
    truth = np.array([(r["x"], r["y"]) for r in records if r["type"] == "truth"])
    grid = load_map(maps[name])
    r, c, inside = grid.cells(truth[:, 0], truth[:, 1])
    assert len(truth) > 300 and inside.all()
    assert float(grid.obstacle_distance[r, c].min()) >= RADIUS - grid.resolution
    assert np.hypot(*np.diff(truth, axis=0).T).sum() > 3.0  # it patrolled (11 m on turtlebot3_world's short route)
    assert all(d["kind"] == "collision" for d in records if d["type"] == "disturbance")


@pytest.mark.parametrize("off_map", ["unknown", "wall"])
def test_off_the_map_the_scanner_and_the_model_agree(tmp_path, off_map):
    """On a map whose free space runs to the image border: with `unknown` the beams that
    leave the map return nothing, with `wall` they end at the border, and in both the
    model finds every returned endpoint on an obstacle. Tracking from the true pose then
    holds (the issue measured 0-15 % of scans within 20 cm / 10 deg when the scanner took
    the outside for a wall and the model for empty space)."""
    grid = load_map(nav2_style_map(tmp_path, off_map))
    scanner = ScannerConfig(max_range=30.0)
    sim = CorridorSim(grid, CorridorSimConfig(scanner=scanner), seed=1, pose=(2.5, 2.0, 0.0))
    scan = sim.scanner.scan(tuple(sim.pose), 0.0)
    ranges = np.asarray(scan["ranges"])
    angles = scan["angle_min"] + scan["angle_increment"] * np.arange(len(ranges))
    th = sim.pose[2] + angles
    toward_open_side = np.abs(th) < math.radians(20)  # the right side has no wall: the beams leave the map
    if off_map == "unknown":
        assert (ranges[toward_open_side] == 0).all()
    else:
        ends = sim.pose[0] + ranges[toward_open_side] * np.cos(th[toward_open_side])
        assert np.all(np.abs(ends - 6.0) < 3 * grid.resolution + 0.05)  # the image's right border, x = 6 m
    back = ranges > 0
    ex, ey = sim.pose[0] + ranges[back] * np.cos(th[back]), sim.pose[1] + ranges[back] * np.sin(th[back])
    d = grid.padded_field("obstacle", grid.off_map_pad(30.0)).take(grid.padded_index(ex, ey))
    assert np.percentile(d, 95) < 2 * grid.resolution  # where the scanner's beams end, the model sees a wall

    cfg = ScanFilterConfig(particles=1000)
    loc = ScanLocalizer(grid, cfg, seed=2)
    loc.reset(tuple(sim.pose), 0.05, 0.02)
    ok = []
    for target in ((4.5, 2.0), (4.5, -2.5), (-4.5, -2.5), (-4.5, 2.0)):
        for _ in range(200):
            if math.hypot(target[0] - sim.pose[0], target[1] - sim.pose[1]) < 0.1:
                break
            odom, scan, truth = [r for r in sim.step(drive_command(sim.pose, target, 0.5)) if r["type"] != "disturbance"]
            loc.odometry(odom["t"], odom["dx"], odom["dy"], odom["dtheta"])
            e = loc.scan(scan)
            ok.append(math.hypot(e.x - truth["x"], e.y - truth["y"]) <= 0.2
                      and abs(wrap_one(e.theta - truth["theta"])) <= math.radians(10))
    assert len(ok) > 150 and np.mean(ok) >= 0.95, np.mean(ok)
