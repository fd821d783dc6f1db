"""Real laser logs: the CARMEN importer, maps built from logs, and localization on
the shared corrected CARMEN logs (ACES, CSAIL) against their corrected poses."""

import gzip
import math

import numpy as np
import pytest

from onboard.logs.log_format import read_log
from tools.cli import main
from tools.common import shared_data
from tools.importers.carmen import CarmenError, flaser_angles, read_carmen


def _flaser(ranges, pose, t):
    r = " ".join(f"{v:g}" for v in ranges)
    x, y, th = pose
    return f"FLASER {len(ranges)} {r} {x} {y} {th} {x} {y} {th} {t} host {t}"


def _odom(pose, t):
    return f"ODOM {pose[0]} {pose[1]} {pose[2]} 0 0 0 {t} host {t}"


def test_a_corrected_carmen_log(tmp_path):
    """The corrected-log convention: each scan carries its corrected pose, the ODOM chain
    restarts there (clock 0); the steps are the chain's; the clock stepping back is held."""
    lines = ["# CARMEN", "PARAM robot_frontlaser_offset 0.0 nohost 0",
             _odom((0, 0, 0), 0.1), _odom((0.5, 0, 0), 0.5),
             _flaser([1.0, 50.0, 2.0], (0.5, 0.0, 0.0), 0.5),
             _odom((0.5, 0.0, 0.0), 0),  # the restart at the scan's pose
             _odom((0.5, 0.5, math.pi / 2), 0.9), _odom((0.5, 1.0, math.pi / 2), 0.8),  # a clock step back
             _flaser([3.0, 4.0, 50.0], (0.45, 1.02, 1.6), 0.8), "NEFF 12.3"]
    path = tmp_path / "c.log.gz"
    path.write_bytes(gzip.compress("\n".join(lines).encode()))
    imp = read_carmen(path)
    assert imp.corrected and imp.max_range == 50.0
    assert imp.counts["odometry_restarts"] == 1 and imp.counts["clock_steps_back"] == 2  # the ODOM and the scan at 0.8
    kinds = [r["type"] for r in imp.records]
    assert kinds == ["odometry", "truth", "scan", "odometry", "odometry", "truth", "scan"]
    odo = [r for r in imp.records if r["type"] == "odometry"]
    assert (odo[0]["dx"], odo[0]["dy"], odo[0]["dtheta"]) == pytest.approx((0.5, 0.0, 0.0))
    assert (odo[1]["dx"], odo[1]["dy"], odo[1]["dtheta"]) == pytest.approx((0.0, 0.5, math.pi / 2))  # seen from (0.5,0,0)
    assert (odo[2]["dx"], odo[2]["dy"], odo[2]["dtheta"]) == pytest.approx((0.5, 0.0, 0.0))  # forward along +y
    scans = [r for r in imp.records if r["type"] == "scan"]
    assert scans[0]["ranges"] == [1.0, 0.0, 2.0] and scans[1]["ranges"] == [3.0, 4.0, 0.0]  # max reading: none
    truth = [r for r in imp.records if r["type"] == "truth"]
    assert (truth[1]["x"], truth[1]["y"], truth[1]["theta"]) == pytest.approx((0.45, 1.02, 1.6))
    times = [r["t"] for r in imp.records]
    assert times == sorted(times)
    assert read_carmen(path, truth="no").records[1]["type"] == "scan"


def test_flaser_angles_and_robotlaser1(tmp_path):
    assert flaser_angles(181) == pytest.approx((-math.pi / 2, math.pi / 180))
    assert flaser_angles(180) == pytest.approx((-math.pi / 2, math.pi / 180))
    assert flaser_angles(361) == pytest.approx((-math.pi / 2, math.pi / 360))
    # ROBOTLASER1: start fov res maxrange accuracy mode n ranges m remissions laser(3) robot(3) tv rv fsd ssd turn t
    line = ("ROBOTLASER1 0 -1.5708 3.14159 0.0174533 8.0 0.01 0 3 1.0 8.0 2.0 0 "
            "1.2 2.0 0 1.0 2.0 0 0 0 0 0 0 5.0 host 5.0")
    path = tmp_path / "r.log"
    path.write_text(line + "\n")
    imp = read_carmen(path, truth="yes")
    assert imp.laser_pose == pytest.approx((0.2, 0.0, 0.0))  # the laser 0.2 m ahead of the robot
    scan = next(r for r in imp.records if r["type"] == "scan")
    assert scan["angle_min"] == pytest.approx(-1.5708) and scan["ranges"] == [1.0, 0.0, 2.0]


def test_bad_carmen_input_is_one_line(tmp_path, capsys):
    (tmp_path / "a.log").write_text("ODOM 1 2\n")
    with pytest.raises(CarmenError, match="line 1: a malformed ODOM line"):
        read_carmen(tmp_path / "a.log")
    (tmp_path / "b.log").write_text("ODOM 0 0 0 0 0 0 1 h 1\n")
    with pytest.raises(CarmenError, match="no FLASER or ROBOTLASER1"):
        read_carmen(tmp_path / "b.log")
    (tmp_path / "out.log").write_bytes(b"mine")
    assert main(["import", "carmen", str(tmp_path / "b.log"), "--out", str(tmp_path / "out.log")]) == 2
    assert (tmp_path / "out.log").read_bytes() == b"mine"  # a failed import keeps what was there
    assert "no FLASER" in capsys.readouterr().err


def test_a_map_from_a_simulated_log_matches_the_map_it_ran_in(tmp_path):
    """map from-log on the corridor simulator's log (truth poses): the walls it finds are
    the map's walls (within a cell), and the map loads back as map_server would read it."""
    from hal.sim.corridor_sim import simulate_corridor
    from onboard.laser.occupancy_map import load_map
    from onboard.logs.log_format import LogWriter

    log = tmp_path / "c.log"
    with LogWriter(log) as w:
        for rec in simulate_corridor(load_map("corridor"), "corridor", [(2.0, 1.0), (11.0, 1.0), (2.0, 1.2)], seed=3):
            w.write(rec)
    out = tmp_path / "built.yaml"
    assert main(["map", "from-log", str(log), "--out", str(out)]) == 0
    built = load_map(out, cache=False)
    header = next(iter(read_log(log)))
    source = load_map(header["map"])
    ys, xs = np.nonzero(built.obstacle)
    wx = built.origin[0] + (xs + 0.5) * built.resolution
    wy = built.origin[1] + (ys + 0.5) * built.resolution
    r, c, inside = source.cells(wx, wy)
    near_wall = source.obstacle_distance[r, c] <= 1.5 * source.resolution
    assert inside.all() and near_wall.mean() > 0.95  # what it calls a wall is one
    assert built.known_free.sum() > 1000


SHARED = shared_data("carmen")
needs_shared = pytest.mark.skipif(SHARED is None, reason="../shared/data/carmen not present")


@pytest.fixture(scope="module")
def shared_logs(tmp_path_factory):
    from tools.experiments.laser_logs import odd_scan_records, prepare

    work = tmp_path_factory.mktemp("carmen")
    out = {}
    for name in ("aces", "csail"):
        log, yaml = prepare(str(SHARED / f"{name}-corrected.log.gz"), str(work))
        out[name] = (*odd_scan_records(log), yaml)
    return out


@needs_shared
@pytest.mark.parametrize("name", ["aces", "csail"])
def test_tracking_a_real_log_from_its_first_corrected_pose(shared_logs, name):
    from tools.experiments.laser_logs import localize

    header, records, yaml = shared_logs[name]
    run = localize(header, records, yaml, seed=0, start="truth")
    assert run.first_fix_s == 0 and run.max_cm < 100 and run.jumps == 0
    assert run.within >= 0.95 and run.median_cm <= 8.0
    # confidence that matches the evidence: about 95 % of the errors inside the cloud's 95 %
    # ellipsoid (92.6-96.4 % measured; at 30 effective beams, over-confident, 79-82 %)
    assert 0.88 <= run.covered <= 0.99, run


@needs_shared
def test_the_likelihood_near_the_corrected_pose_is_sharp_but_not_absolute(shared_logs):
    """`bench --laser-logs --spread` on ACES: the tempered likelihood over +-1 m, +-0.5 rad
    around the corrected pose spans about 10^28-10^35 (every beam counted whole: 10^165-10^207,
    so one scan would hand a pose the whole set); a tenth of the box a fraction of that."""
    from onboard.runtime.settings import settings_from_header
    from tools.experiments.laser_logs import likelihood_spread

    header, records, yaml = shared_logs["aces"]
    robot = settings_from_header(header).robot
    s = likelihood_spread(records, yaml, robot)
    tempered, whole = s["tempered"], s["every beam"]
    assert len(tempered) >= 40 and np.isfinite(tempered).all()
    assert (tempered[:, 1] < tempered[:, 0]).all() and (whole[:, 1] < whole[:, 0]).all()  # the narrow box spans less
    # no markers on these logs: tempering scales the spread by effective_beams / beams (<= 60)
    ratio = whole / tempered
    assert (ratio >= 1.0).all() and (ratio <= 60 / robot.scan.model.effective_beams + 1e-9).all()
    assert 20 < np.median(tempered[:, 0]) < 45 and 3 < np.median(tempered[:, 1]) < 12


@needs_shared
def test_bench_prints_the_spread_as_configured(tmp_path, capsys):
    robot = tmp_path / "r.toml"
    robot.write_text("[scan.model]\neffective_beams = 30.0\n")
    assert main(["bench", "--laser-logs", str(SHARED / "csail-corrected.log.gz"), "--spread", "--config", str(robot)]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("  csail")]
    assert [r.split("|")[1].strip() for r in rows] == ["30 effective beams", "every beam"], rows
    assert main(["bench", "--spread"]) == 2 and "--laser-logs option" in capsys.readouterr().err


def _corridor_log(path, seed=4):
    from hal.sim.corridor_sim import simulate_corridor
    from onboard.laser.occupancy_map import load_map
    from onboard.logs.log_format import LogWriter

    with LogWriter(path) as w:
        for rec in simulate_corridor(load_map("corridor"), "corridor", [(2.0, 1.0), (9.0, 1.0)], seed=seed):
            w.write(rec)
    return path


def test_an_initial_pose_for_replay_and_run(tmp_path):
    """--initial-pose starts a Gaussian cloud there; `run` records it in the header, so a
    replay of the recording starts the same way (bit for bit); bad values are one line."""
    import json

    from onboard.runtime.settings import parse_initial_pose

    log = _corridor_log(tmp_path / "c.log")
    out = tmp_path / "e.jsonl"
    assert main(["replay", str(log), "--initial-pose", "2.0,1.0,0.0,0.05,0.02", "--out", str(out)]) == 0
    first = json.loads(out.read_text().splitlines()[0])
    assert abs(first["x"] - 2.0) < 0.15 and abs(first["y"] - 1.0) < 0.15
    rec = tmp_path / "run.log"
    assert main(["run", "--hal", f"replay://{log}", "--fast", "--quiet", "--telemetry", "none", "--record", str(rec),
                 "--initial-pose", "2,1,0", "--cycles", "40"]) == 0
    header = next(iter(read_log(rec)))
    assert header["initial_pose"] == [2.0, 1.0, 0.0, 0.2, 0.1]
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    assert main(["replay", str(rec), "--out", str(a)]) == 0 and main(["replay", str(rec), "--out", str(b)]) == 0
    assert a.read_text() == b.read_text() and abs(json.loads(a.read_text().splitlines()[0])["x"] - 2.0) < 0.3
    with pytest.raises(Exception, match="3 or 5 finite numbers"):
        parse_initial_pose("1,2")
    assert main(["replay", str(log), "--initial-pose", "1,2,nan"]) == 2


def test_a_replay_runs_at_the_logs_own_rate(tmp_path):
    """An imported or simulated log's header says its record rate: the loop runs at it."""
    from onboard.runtime.launcher import build, parse_launch

    log = _corridor_log(tmp_path / "c.log")
    runtime, _ = build(parse_launch(["--hal", f"replay://{log}", "--fast", "--telemetry", "none"]))
    try:
        assert runtime.cfg.rate == 10.0  # the corridor simulator's scan rate, not the legged robot's 30 Hz
    finally:
        runtime.close()


def test_set_pose_takes_a_spread():
    from onboard.runtime.driver import Driver
    from onboard.errors import ConfigError
    from onboard.laser.occupancy_map import load_map
    from onboard.laser.scan_localizer import ScanLocalizer

    driver = Driver(ScanLocalizer(load_map("corridor")))
    driver.control({"cmd": "set_pose", "x": 3.0, "y": 1.0, "theta": 0.0, "sigma_xy": 0.01, "sigma_theta": 0.01})
    pose = driver.loc.pf.pose
    assert np.std(pose[0]) < 0.02 and abs(np.mean(pose[0]) - 3.0) < 0.01
    with pytest.raises(ConfigError, match="sigma_xy and sigma_theta"):
        driver.control({"cmd": "set_pose", "x": 3.0, "y": 1.0, "theta": 0.0, "sigma_xy": -1})


@needs_shared
@pytest.mark.slow
@pytest.mark.parametrize("name", ["aces", "csail"])
def test_global_localization_on_real_logs_over_ten_seeds(shared_logs, name):
    """From a uniform start, over 10 seeds: the first fix within 15 s, >= 95 % of scans within
    20 cm / 10 deg after it, a median <= 6 cm, no jump over 1 m after it, and a cloud as wide as
    its errors: about 95 % of them inside its 95 % ellipsoid (issue 20). (The ACES
    building is nearly the same turned by a half turn: without the global start's refinement one
    seed settled on the turned pose until the scans told them apart, 138 s in.)"""
    from tools.experiments.laser_logs import localize

    header, records, yaml = shared_logs[name]
    runs = [localize(header, records, yaml, seed=seed) for seed in range(10)]
    for seed, run in enumerate(runs):
        assert run.jumps == 0 and run.within >= 0.95 and run.median_cm <= 6.0, (seed, run)
        assert run.first_fix_s <= 15.0, (seed, run)
        assert 0.88 <= run.covered <= 0.99, (seed, run)  # 92.6-96.8 % measured (docs/results/laser-logs.md)


def test_an_imported_log_without_a_map_asks_for_one(tmp_path, capsys):
    lines = [_odom((0, 0, 0), 0.1), _odom((0.3, 0, 0), 0.5), _flaser([1.0, 2.0, 50.0], (0.3, 0.0, 0.0), 0.5)]
    (tmp_path / "c.log").write_text("\n".join(lines) + "\n")
    assert main(["import", "carmen", str(tmp_path / "c.log"), "--out", str(tmp_path / "o.log")]) == 0
    assert main(["replay", str(tmp_path / "o.log")]) == 2
    assert "names no map" in capsys.readouterr().err


def _write_bag(path, storage, scans, poses, laser=(0.15, 0.0, 0.0)):
    """A bag (ROS 2 sqlite3 or MCAP, or ROS 1) of LaserScan on /scan, Odometry on /odom and the
    scanner's static tf."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:  # rosbags' noetic store lacks tf2_msgs: its one-line definition
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Point, Quaternion, Pose = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Pose"]
    Vector3, Twist = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Twist"]

    def header(t, frame):
        stamp = Time(sec=int(t), nanosec=int(round((t % 1) * 1e9)))
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    def serialize(msg, kind):
        return ts.serialize_ros1(msg, kind) if ros1 else ts.serialize_cdr(msg, kind)

    def quat(th):
        return Quaternion(x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))

    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}.get(storage)
    with (Writer1(path) if ros1 else Writer(path, version=9, storage_plugin=plugin)) as w:
        c_scan = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        c_odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        c_tf = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        tf = T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=header(0.0, "base_link"), child_frame_id="laser",
            transform=T["geometry_msgs/msg/Transform"](translation=Vector3(x=laser[0], y=laser[1], z=0.2),
                                                        rotation=quat(laser[2])))])
        w.write(c_tf, 0, serialize(tf, "tf2_msgs/msg/TFMessage"))
        for t, (x, y, th) in poses:
            odo = T["nav_msgs/msg/Odometry"](
                header=header(t, "odom"), child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=Pose(position=Point(x=x, y=y, z=0.0),
                                                                         orientation=quat(th)),
                                                               covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=Twist(linear=Vector3(x=0.0, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36)))
            w.write(c_odom, int(t * 1e9), serialize(odo, "nav_msgs/msg/Odometry"))
        for t, ranges in scans:
            scan = T["sensor_msgs/msg/LaserScan"](
                header=header(t, "laser"), angle_min=-1.5, angle_max=1.5, angle_increment=1.0, time_increment=0.0,
                scan_time=0.1, range_min=0.1, range_max=10.0, ranges=np.array(ranges, np.float32),
                intensities=np.zeros(len(ranges), np.float32))
            w.write(c_scan, int(t * 1e9), serialize(scan, "sensor_msgs/msg/LaserScan"))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap", "ros1"])
def test_a_bag_imports_back_with_its_scans_and_odometry(tmp_path, storage):
    """ROS 2 bags (both storages) and a ROS 1 bag, written here with `rosbags`."""
    pytest.importorskip("rosbags")
    poses = [(0.1 * k, (0.05 * k, 0.02 * k, 0.03 * k)) for k in range(1, 21)]
    scans = [(0.1 * k + 0.05, [1.0 + 0.01 * k, 2.0, 11.0, float("nan")]) for k in range(1, 20)]
    bag = tmp_path / (f"run-{storage}" + (".bag" if storage == "ros1" else ""))
    _write_bag(bag, storage, scans, poses)
    out = tmp_path / "run.log"
    assert main(["import", "rosbag", str(bag), "--out", str(out)]) == 0
    recs = list(read_log(out))
    header = recs[0]
    assert header["source"] == "rosbag" and header["robot"]["scan"]["model"]["laser_pose"] == pytest.approx([0.15, 0, 0])
    got_scans = [r for r in recs if r["type"] == "scan"]
    assert len(got_scans) == len(scans)
    for r, (t, ranges) in zip(got_scans, scans):
        assert r["t"] == pytest.approx(t, abs=1e-6) and r["angle_min"] == -1.5 and r["angle_increment"] == 1.0
        assert r["ranges"] == pytest.approx([np.float32(ranges[0]), 2.0, 0.0, 0.0])  # beyond range_max, NaN: none
    steps = [r for r in recs if r["type"] == "odometry"]
    assert len(steps) == len(poses) - 1
    x, y, th = poses[0][1]
    for r in steps:  # the steps add back up to the poses
        c, s = math.cos(th), math.sin(th)
        x, y, th = x + c * r["dx"] - s * r["dy"], y + s * r["dx"] + c * r["dy"], th + r["dtheta"]
    assert (x, y, th) == pytest.approx(poses[-1][1], abs=1e-9)
    times = [r["t"] for r in recs[1:]]
    assert times == sorted(times)
    assert main(["import", "rosbag", str(bag), "--scan-topic", "/nope", "--out", str(tmp_path / "x.log")]) == 2


def test_the_simulated_scanner_is_the_robots(tmp_path):
    """sim://?map=... simulates the robot's [scanner] (angles, beams, range); the URL overrides."""
    from onboard.runtime.launcher import build, parse_launch

    robot = tmp_path / "robot.toml"
    robot.write_text("[runtime]\nrate = 10.0\ntask = \"scan\"\n[scanner]\nangle_min = -1.5707963\n"
                     "angle_increment = 0.0174533\nbeams = 181\nmax_range = 8.0\n")
    for url, beams, max_range in (("sim://?map=corridor", 181, 8.0), ("sim://?map=corridor&max_range=3&beams=91", 91, 3.0)):
        runtime, _ = build(parse_launch(["--hal", url, "--config", str(robot), "--fast", "--telemetry", "none"]))
        try:
            cfg = runtime.backend.sim.scanner.cfg
            assert (cfg.beams, cfg.max_range) == (beams, max_range) and cfg.angle_min == pytest.approx(-1.5707963)
            scan = next(r for r in runtime.backend.poll() if r["type"] == "scan")
            assert len(scan["ranges"]) == beams and max(scan["ranges"]) < max_range
        finally:
            runtime.close()
