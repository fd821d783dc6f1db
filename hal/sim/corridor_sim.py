"""A wheeled robot with a laser scanner in an occupancy map (the reflective-
marker paper's setting): velocity commands move the true pose, wheel
odometry reports what the encoders measured, and the simulated scanner
(hal.sim.scanner_sim) scans from the true pose at a fixed rate.

Odometry error is physical: the true motion is the measured one scaled by a
per-run wheel-calibration error (`scale_sigma`, drawn once, as a wrong wheel
diameter), plus per-step slip proportional to distance and turn. One
`step(command)` is one scan period and yields that period's `odometry`,
`scan` and `truth` records (log format, docs/log-format.md). The body (a disc of
`robot_radius`) cannot enter an obstacle or leave the map: a step that would
stays where it was (turning still turns), the encoders report the commanded
motion, and a `disturbance` record of kind `collision` says so.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from hal.sim.scanner_sim import ScannerConfig, SimScanner
from onboard.resources import portable
from onboard.angles import wrap_angle
from onboard.logs.log_format import LOG_VERSION
from onboard.filter.motion_model import compose


@dataclass(frozen=True)
class CorridorSimConfig:
    scan_rate: float = 10.0  # Hz: the S300's continuous output runs faster; AMCL uses ~10 Hz
    scale_sigma: float = 0.02  # per-run wheel-calibration error (fraction of distance)
    slip_per_m: float = 0.02  # m of translation noise per m driven (per step)
    turn_slip_per_m: float = 0.02  # rad of heading noise per m driven
    turn_slip_per_rad: float = 0.05  # rad of heading noise per rad turned
    scanner: ScannerConfig = field(default_factory=lambda: ScannerConfig(max_range=4.0))
    robot_radius: float = 0.2  # m: the body; a step that would put it nearer an obstacle (or off the map) is not taken

    def validate(self):
        if not self.scan_rate > 0:
            raise ValueError("scan_rate must be > 0")
        for name in ("scale_sigma", "slip_per_m", "turn_slip_per_m", "turn_slip_per_rad", "robot_radius"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")


class CorridorSim:
    """The true pose, the odometry it produces and the scans it sees."""

    def __init__(self, grid, cfg=CorridorSimConfig(), seed=0, pose=(1.0, 1.0, 0.0)):
        self.grid, self.cfg = grid, cfg
        self.rng = np.random.default_rng(seed)
        self.scale = 1.0 + cfg.scale_sigma * self.rng.standard_normal()
        self.scanner = SimScanner(grid, cfg.scanner, seed=int(self.rng.integers(2**63)))
        self.pose = np.array(pose, float)
        self.t = 0.0
        self.collisions = 0  # steps a wall stopped

    @property
    def dt(self):
        return 1.0 / self.cfg.scan_rate

    def step(self, command):
        """Drive one scan period at `command` = (vx, vy, vtheta) (m/s, m/s, rad/s,
        robot frame); returns [odometry, scan, truth] records."""
        c, dt = self.cfg, self.dt
        dx, dy, dth = (float(v) * dt for v in command)  # what the encoders measure
        dist = math.hypot(dx, dy)
        e = self.rng.standard_normal(3)
        tx = dx * self.scale + c.slip_per_m * dist * e[0]
        ty = dy * self.scale + c.slip_per_m * dist * e[1]
        tth = dth + (c.turn_slip_per_m * dist + c.turn_slip_per_rad * abs(dth)) * e[2]
        new = np.array(compose(*self.pose, tx, ty, tth), float)
        self.t = round(self.t + dt, 9)
        out = []
        if self.blocked(new[0], new[1]) and not self.blocked(self.pose[0], self.pose[1]):
            # the body would touch a wall: it stays (it may still turn); the wheels turned, and the
            # encoders say so, as a robot pushing against a wall reports motion it does not make
            new[:2] = self.pose[:2]
            if self.blocked(new[0], new[1]):
                new[:] = self.pose
            self.collisions += 1
            out.append({"type": "disturbance", "t": self.t, "kind": "collision"})
        self.pose[:] = new
        return out + [{"type": "odometry", "t": self.t, "dx": dx, "dy": dy, "dtheta": dth},
                      self.scanner.scan(tuple(self.pose), self.t),
                      self.truth_record()]

    def blocked(self, x, y):
        """Whether the body at (x, y) would overlap an obstacle or leave the map."""
        r, c, inside = self.grid.cells(x, y)
        return not bool(inside) or float(self.grid.obstacle_distance[r, c]) < self.cfg.robot_radius

    def truth_record(self):
        x, y, th = (float(v) for v in self.pose)
        return {"type": "truth", "t": self.t, "x": x, "y": y, "theta": th}


def drive_command(pose, target, speed, turn_gain=2.0):
    """Velocity command (robot frame) that drives from `pose` towards `target` (x, y):
    forward at `speed` m/s, steering by the heading error; slower when facing away."""
    bearing = wrap_angle(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2])
    return speed * max(math.cos(bearing), 0.0), 0.0, turn_gain * float(bearing)


def corridor_header(map_path, seed, cfg: CorridorSimConfig, scenario=None):
    """The log header of a corridor run; the map's path made absolute so a replay
    from another directory finds it."""
    header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": "sim", "map": portable("maps", map_path),
              "seed": seed, "rate": cfg.scan_rate, "scanner_max_range": cfg.scanner.max_range}
    return header if scenario is None else dict(header, scenario=scenario)


def simulate_corridor(grid, map_path, waypoints, speed=0.3, seed=0, cfg=CorridorSimConfig(), start=None):
    """Yield the log records of a drive through `waypoints` [(x, y), ...] at `speed`
    m/s, steered by the true pose (a fixed trajectory, as in the paper): a header,
    the starting truth, then per scan odometry, scan and truth records."""
    points = [tuple(map(float, w)) for w in waypoints]
    if start is None:
        (x0, y0), (x1, y1) = points[0], points[1] if len(points) > 1 else (points[0][0] + 1, points[0][1])
        start = (x0, y0, math.atan2(y1 - y0, x1 - x0))
    sim = CorridorSim(grid, cfg, seed, start)
    yield corridor_header(map_path, seed, cfg, "waypoints")
    yield sim.truth_record()
    for target in points[1:] if len(points) > 1 else points:
        budget = 3.0 * math.hypot(target[0] - sim.pose[0], target[1] - sim.pose[1]) / (speed * sim.dt) + 50
        while math.hypot(target[0] - sim.pose[0], target[1] - sim.pose[1]) > speed * sim.dt and budget > 0:
            budget -= 1  # a target the drive cannot settle on is left after 3x its straight-line time
            yield from sim.step(drive_command(sim.pose, target, speed))
