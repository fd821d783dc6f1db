"""Scripted scenarios for the simulator: where the robot walks and what
disturbs it. Scenario drivers use the on-board behaviour (`onboard.behaviour.behaviour`)
but steer it by the true pose, standing in for an operator; the robot's own
runs steer it by the estimate (`tools/experiments/paper.py`, the runtime).

`simulate(...)` yields log records (see docs/log-format.md) frame by frame.
"""

import math

import numpy as np

from hal.sim.simulator import SimConfig, Simulator
from onboard.behaviour.behaviour import BehaviourConfig, WaypointFollower, go_to_point
from onboard.errors import ConfigError
from onboard.behaviour.waypoints import figure8_waypoints, load_points
from onboard.logs.log_format import LOG_VERSION

SCENARIOS = ("figure-8", "random-walk", "waypoints", "stand")
CAMERAS = ("landmarks", "frames")  # what the simulated camera delivers
DISTURBANCES = ("none", "collision", "kidnap", "mixed", "fall", "pickup")  # mixed: collision and kidnap in turn
class Driver:
    """Steers the simulated robot by truth along a scenario."""

    def __init__(self, scenario, field, sim_cfg, rng):
        if scenario not in SCENARIOS:
            raise ConfigError(f"unknown scenario '{scenario}' (known: {', '.join(SCENARIOS)})")
        self.scenario, self.field, self.rng = scenario, field, rng
        self.behaviour = BehaviourConfig(max_speed=sim_cfg.max_speed, max_turn_rate=sim_cfg.max_turn_rate)
        self.k = 0
        self.pause_until = None
        self.points = {"figure-8": figure8_waypoints(field), "waypoints": load_points()}.get(scenario, [])
        if scenario == "figure-8":
            self.follower = WaypointFollower(self.points, self.behaviour)
        self.target = self._random_point() if scenario == "random-walk" else None

    def start_pose(self):
        if self.scenario == "figure-8":
            return (0.0, 0.0, math.atan2(self.points[1][1], self.points[1][0]))
        if self.scenario == "waypoints":
            return (0.0, 0.0, 0.0)
        return (*self._random_point(), float(self.rng.uniform(-math.pi, math.pi)))

    def _random_point(self):
        hx, hy = self.field.length / 2 - 0.4, self.field.width / 2 - 0.4
        return (float(self.rng.uniform(-hx, hx)), float(self.rng.uniform(-hy, hy)))

    def command(self, pose, t):
        if self.scenario == "stand":
            return 0.0, 0.0, 0.0
        if self.scenario == "figure-8":
            return self.follower.command(pose)
        if self.scenario == "random-walk":
            tx, ty = self.target
            if math.hypot(tx - pose[0], ty - pose[1]) < 0.15:
                self.target = tx, ty = self._random_point()
            heading = math.atan2(ty - pose[1], tx - pose[0])  # pass through, facing onwards
            return go_to_point(pose, (tx, ty, heading), self.behaviour)[0]
        # waypoints: walk to each point and its heading, then stand 2 s scanning.
        if self.pause_until is not None:
            if t >= self.pause_until:
                self.pause_until = None
                self.k += 1
            return 0.0, 0.0, 0.0
        command, arrived = go_to_point(pose, self.points[self.k % len(self.points)], self.behaviour)
        if arrived:
            self.pause_until = t + 2.0
        return command


class DisturbanceSchedule:
    """Disturb a Simulator every `every` s: collide (body held `hold` s), kidnap,
    or both in turn (`mixed`), fall over (on its side `hold` s), or a pick-up
    (lifted `hold` s, then put down elsewhere); `none` never does."""

    def __init__(self, kind="none", every=30.0, hold=5.0):
        if kind not in DISTURBANCES:
            raise ConfigError(f"unknown disturbance '{kind}' (known: {', '.join(DISTURBANCES)})")
        self.kind, self.every, self.hold = kind, every, hold
        self.next_t = every
        self.count = 0

    def apply(self, sim):
        """Disturb `sim` if one is due at its current time; returns the kind applied or None."""
        if self.kind == "none" or sim.t < self.next_t:
            return None
        self.next_t += self.every
        kind = self.kind if self.kind != "mixed" else ("collision", "kidnap")[self.count % 2]
        self.count += 1
        if kind == "collision":
            sim.collide(self.hold)
        elif kind == "fall":
            sim.fall(self.hold)
        elif kind == "pickup":
            sim.pickup(self.hold)
        else:
            sim.kidnap()
        return kind


def simulate(field, scenario="figure-8", seconds=60.0, seed=0, sim_cfg=SimConfig(),
             disturbance="none", every=30.0, hold=5.0, inline_field=True, camera="landmarks"):
    """Yield the log records of a simulated run: a header, then per frame
    odometry, truth and landmarks records (and a `disturbance` record when one happens).
    camera="frames": a rendered `frame` record (hal.sim.render) instead of the landmarks
    record; the run is otherwise the same, bit for bit (same trajectory)."""
    DisturbanceSchedule(disturbance)  # validates before anything is yielded
    if camera not in CAMERAS:
        raise ConfigError(f"unknown camera '{camera}' (known: {', '.join(CAMERAS)})")
    rng = np.random.default_rng(seed)
    driver = Driver(scenario, field, sim_cfg, rng)
    sim = Simulator(field, sim_cfg, seed=int(rng.integers(2**63)), pose=driver.start_pose())
    yield {
        "type": "header", "t": 0.0, "version": LOG_VERSION, "source": "sim",
        "field": field.to_dict() if inline_field else field.name,
        "seed": seed, "scenario": scenario, "disturbance": disturbance,
        "rate": sim_cfg.rate, "camera": camera,
    }
    camera_view = FrameCamera(field, seed) if camera == "frames" else None
    yield truth_record(sim)
    n_frames = int(round(seconds * sim_cfg.rate))
    schedule = DisturbanceSchedule(disturbance, every, hold)
    for _ in range(n_frames):
        yield from frame_records(sim, driver.command(sim.pose, sim.t), schedule, camera_view)


def frame_records(sim, command, schedule, camera_view=None, pan=None, joints=False):
    """Step `sim` one camera frame under a walk `command` (and head `pan`, None: it
    scans by itself) and return that frame's log records, in order: a disturbance
    when `schedule` applies one, odometry, joints (if asked), truth, and the
    camera's record: landmark observations, or a rendered frame from `camera_view`."""
    dx, dy, dth = sim.step(*command, pan=pan)
    t = round(sim.t, 6)
    out = []
    kind = schedule.apply(sim)
    if kind:
        out.append({"type": "disturbance", "t": t, "kind": kind})
    out.append({"type": "odometry", "t": t, "dx": round(dx, 7), "dy": round(dy, 7), "dtheta": round(dth, 7)})
    if joints:
        out.append({"type": "joints", "t": t, "joints": {k: round(v, 6) for k, v in sim.joints().items()}})
    out.append(truth_record(sim))
    observations = sim.observe()  # drawn with either camera, so the random stream and the run stay the same
    out.append(camera_view.record(sim, t) if camera_view is not None
               else {"type": "landmarks", "t": t, "observations": observations})
    return out


class FrameCamera:
    """The image-level camera for a Simulator: its frames rendered (hal.sim.render) at the
    simulator's pose and head pan, with their own noise generator."""

    def __init__(self, field, seed):
        from hal.sim.render import Renderer

        self.renderer = Renderer(field)
        self.rng = np.random.default_rng([seed, 2])

    def record(self, sim, t):
        from onboard.vision.detector import frame_record

        return frame_record(t, self.renderer.frame(tuple(sim.pose), sim.pan, 0.0, self.rng), sim.pan, 0.0)


def truth_record(sim):
    x, y, th = sim.pose
    return {"type": "truth", "t": round(sim.t, 6), "x": round(float(x), 6), "y": round(float(y), 6),
            "theta": round(float(th), 6)}
