"""`sim://?map=corridor&seed=N&x=1&y=1&theta=0&people=0&max_range=4`: a
wheeled robot with a simulated laser scanner in an occupancy map
(hal.sim.corridor_sim), as a backend driven by the loop's walk commands.

Each `poll()` advances the robot by one scan period (1/10 s of simulated time)
under the latest walk command and returns that period's odometry, scan and
truth records; the first poll also gives the starting truth. Parameters:
`map` (a map_server YAML, required), `seed` (int, 0), `x`, `y`, `theta` (start
pose, map frame, m and rad; default where the patrol route starts, facing along
it), `people` (moving occluders, 0), `max_range` (m) and `beams` (default the
robot's [scanner]: angles, beams, range; a SICK S300's without one), `config` (a TOML
file with a [corridor] table of CorridorSimConfig settings). The loop should
run at the scan rate (`[runtime] rate = 10`); a faster loop simulates faster.
"""

import dataclasses

from hal.base import Backend
from hal.sim.corridor_sim import CorridorSim, CorridorSimConfig, corridor_header
from onboard.errors import ConfigError, HalError
from onboard.laser.config import ScannerSpec
from onboard.laser.occupancy_map import load_map
from onboard.tomlconf import from_table, read_toml


class CorridorBackend(Backend):
    simulated = True  # poll() steps the simulated world (and renders its frames)
    def __init__(self, map_path, seed=0, pose=None, cfg=CorridorSimConfig()):
        self.grid = load_map(map_path)
        if pose is None:
            pose = start_pose(self.grid)
        self.sim = CorridorSim(self.grid, cfg, seed, pose)
        self.command = (0.0, 0.0, 0.0)
        self.header = corridor_header(map_path, seed, cfg)
        self._started = False

    @classmethod
    def from_url(cls, params, scanner=None, **_):
        spec = scanner if scanner is not None else ScannerSpec()  # the robot's [scanner]
        map_path = params.get("map")
        seed = params.get("seed", int, 0)
        xyz = [params.get(k, float) for k in ("x", "y", "theta")]
        if any(v is not None for v in xyz) and any(v is None for v in xyz):
            raise HalError(f"{params.url}: give all of x, y and theta, or none")
        people = params.get("people", int, 0)
        max_range = params.get("max_range", float, spec.max_range)
        beams = params.get("beams", int, spec.beams)
        config = params.get("config")
        params.done()
        if people < 0 or not max_range > 0 or beams < 1:
            raise HalError(f"{params.url}: 'people' must be >= 0, 'max_range' > 0 and 'beams' >= 1")
        cfg = load_corridor_config(config)
        cfg = dataclasses.replace(cfg, scanner=dataclasses.replace(
            cfg.scanner, people=people, max_range=max_range, beams=beams, angle_min=spec.angle_min,
            angle_increment=spec.angle_increment))
        return cls(map_path, seed, None if xyz[0] is None else tuple(xyz), cfg)

    def walk(self, vx, vy, vtheta):
        self.command = (float(vx), float(vy), float(vtheta))

    def poll(self):
        out = []
        if not self._started:
            self._started = True
            out.append(self.sim.truth_record())
        return out + self.sim.step(self.command)

    def status(self):
        return {"sim_time": round(self.sim.t, 3)}


def start_pose(grid, clearance=0.2):
    """Where the patrol route starts (a standable place), facing along the route (map frame)."""
    from onboard.behaviour.grid_planner import patrol_route, route_heading

    route = patrol_route(grid, clearance)
    return (*route[0], route_heading(route))


def load_corridor_config(path):
    """CorridorSimConfig from the [corridor] table of a TOML file (None: defaults)."""
    if path is None:
        return CorridorSimConfig()
    data = read_toml(path)
    if not isinstance(data.get("corridor", {}), dict):
        raise ConfigError(f"{path}: [corridor] must be a table")
    return from_table(CorridorSimConfig, data.get("corridor", {}), f"{path}: [corridor]")
