"""The paper's experiments as closed-loop simulations: the simulated robot,
the localizer, and the on-board behaviour steering by the estimate.

Each `run_*` function is one run (one seed, one condition) and returns plain
numbers, so runs can go to worker processes. All randomness comes from the
seed; the same seed gives the same run.
"""

import dataclasses
import math

import numpy as np

from onboard.behaviour.waypoints import figure8_waypoints, load_points
from hal.sim.simulator import Simulator
from onboard.angles import circular_mean, wrap_angle
from onboard.behaviour.behaviour import HeadScanner, WaypointFollower, go_to_point
from onboard.landmarks.config import apply_condition
from onboard.logs.records import LANDMARKS, ODOMETRY
from onboard.runtime.settings import build_driver, landmark_settings

SETTLE_S = 5.0  # s of scanning in place before a task starts
REST_S = 1.0  # s standing after arrival before the true pose is measured (the body coasts to a stop)
POINT_TIMEOUT_S = 40.0  # s allowed to reach one point
KEEPER_HOLD_S = 5.0  # s the keeper keeps its base after first arriving, correcting as its estimate moves
RECOVERY_SAMPLE_S = 0.5  # error sampled twice per second (the paper)
WAYPOINT_REACHED = 0.25  # m: figure-8 waypoints are passed, not stopped at


@dataclasses.dataclass(frozen=True)
class Setup:
    """Everything a run needs (picklable)."""

    field: object
    filter_cfg: object
    calibration: object
    sim_cfg: object
    behaviour: object


class ClosedLoop:
    """Simulator + localizer + head scanner, one camera frame per `step`."""

    def __init__(self, setup, condition, seed, start_pose, behaviour=None, prior="uniform"):
        cfg = apply_condition(setup.filter_cfg, condition)
        self.behaviour = behaviour or setup.behaviour
        self.sim = Simulator(setup.field, setup.sim_cfg, seed=seed, pose=start_pose)
        # the filter is fed as on the robot: records through the runtime's driver
        self.driver = build_driver(landmark_settings(setup.field, cfg, setup.calibration, seed=seed + 7919))
        if prior == "known":
            self.driver.reset(start_pose)  # a Gaussian of 0.1 m and 0.1 rad around it
        self.head = HeadScanner(self.behaviour)
        self.estimate = self.driver.estimate

    @property
    def t(self):
        return self.sim.t

    @property
    def est_pose(self):
        e = self.estimate
        return (e.x, e.y, e.theta)

    def step(self, command=(0.0, 0.0, 0.0)):
        dx, dy, dtheta = self.sim.step(*command, pan=self.head.pan(self.sim.t))
        t = self.sim.t
        self.driver.feed_safely({"type": ODOMETRY, "t": t, "dx": dx, "dy": dy, "dtheta": dtheta})
        self.driver.feed_safely({"type": LANDMARKS, "t": t, "observations": self.sim.observe()})
        self.estimate = self.driver.estimate

    def stand(self, seconds):
        for _ in range(int(round(seconds * self.sim.cfg.rate))):
            self.step()

    def go_to(self, target, timeout):
        """Walk to target by the estimate until the behaviour believes it arrived.
        Returns (seconds taken, arrived?)."""
        t0 = self.t
        while self.t - t0 < timeout:
            command, arrived = go_to_point(self.est_pose, target, self.behaviour)
            if arrived:
                return self.t - t0, True
            self.step(command)
        return self.t - t0, False

    def hold(self, target, seconds):
        """Keep to `target` for `seconds`: walk again whenever the estimate says the
        robot has left it (a keeper guarding its base)."""
        for _ in range(int(round(seconds * self.sim.cfg.rate))):
            command, _ = go_to_point(self.est_pose, target, self.behaviour)
            self.step(command)

    def arrive(self, target, timeout):
        """go_to, then stand REST_S while the body comes to rest; the true error
        against the target is measured there, as a tape measure would.
        Returns (seconds to arrival, arrived?, position error m, angle error rad)."""
        took, arrived = self.go_to(target, timeout)
        self.stand(REST_S)
        return (took, arrived, *self.true_error(target))

    def true_error(self, target):
        """Position (m) and angle (rad) error of the true pose against a target pose."""
        x, y, th = self.sim.pose
        return math.hypot(x - target[0], y - target[1]), abs(float(wrap_angle(th - target[2])))

    def estimate_error(self):
        x, y, th = self.sim.pose
        e = self.estimate
        return math.hypot(e.x - x, e.y - y), abs(float(wrap_angle(e.theta - th)))


def run_accuracy(setup, condition, seed):
    """Tables I-II: visit the 14 points; error of the true pose against each target
    where the robot stops when it believes it has arrived, and the time for the
    whole sequence (walking only; the rest after each arrival not counted)."""
    points = load_points()
    loop = ClosedLoop(setup, condition, seed, (0.0, 0.0, 0.0))
    loop.stand(SETTLE_S)
    pos, ang, timeouts, total = [], [], 0, 0.0
    for p in points:
        took, arrived, e_pos, e_ang = loop.arrive(p, POINT_TIMEOUT_S)
        total += took
        timeouts += not arrived
        pos.append(e_pos)
        ang.append(e_ang)
    return {"position": pos, "angle": ang, "time": total, "timeouts": timeouts}


def run_stability(setup, condition, seed, point, settle=10.0, record=20.0):
    """Table III: placed at a point (uniform prior), `settle` s to localize, then
    `record` s standing with the head scanning; deviation of the estimates:
    mean distance from their mean position, mean angle from their circular mean."""
    p = load_points()[point]
    loop = ClosedLoop(setup, condition, seed, p)
    loop.stand(settle)
    est = []
    for _ in range(int(round(record * setup.sim_cfg.rate))):
        loop.step()
        est.append(loop.est_pose)
    est = np.array(est)
    mx, my = est[:, 0].mean(), est[:, 1].mean()
    mt = circular_mean(est[:, 2])
    return {
        "position": float(np.hypot(est[:, 0] - mx, est[:, 1] - my).mean()),
        "angle": float(np.abs(wrap_angle(est[:, 2] - mt)).mean()),
    }


def run_keeper(setup, extended, seed, trips=3):
    """Table IV: the keeper is put down at the field centre (random heading; the
    filter starts again from a uniform prior, as after a pick-up), scans for
    SETTLE_S, walks back to its base (point 1), keeps it for KEEPER_HOLD_S
    (walking again whenever its estimate says it has left), and then stops
    where it believes it is. Error of the true pose against the base, and time
    from put-down to the first arrival."""
    behaviour = dataclasses.replace(setup.behaviour, extended_motion_model=extended)
    base = load_points()[0]
    rng = np.random.default_rng(seed)
    loop = ClosedLoop(setup, "all", seed, base, behaviour=behaviour)
    out = {"position": [], "angle": [], "time": []}
    for _ in range(trips):
        loop.sim.place((0.0, 0.0, float(rng.uniform(-math.pi, math.pi))))
        loop.driver.reset(None)
        loop.stand(SETTLE_S)
        took, _ = loop.go_to(base, POINT_TIMEOUT_S)
        loop.hold(base, KEEPER_HOLD_S)
        _, _, e_pos, e_ang = loop.arrive(base, POINT_TIMEOUT_S)
        out["position"].append(e_pos)
        out["angle"].append(e_ang)
        out["time"].append(SETTLE_S + took)
    return out


def run_recovery(setup, condition, disturbance, seed, seconds, every=30.0, hold=5.0):
    """Tables V-VI: walk a figure-8 by the estimate with the head scanning; every
    `every` s collide (body held `hold` s) or kidnap (teleport, random heading);
    sample the estimate's error twice per second. Returns the samples and, for
    each, the time since the last disturbance."""
    waypoints = figure8_waypoints(setup.field)
    start = (0.0, 0.0, math.atan2(waypoints[1][1], waypoints[1][0]))
    loop = ClosedLoop(setup, condition, seed, start, prior="known")
    follower = WaypointFollower(waypoints, loop.behaviour, reached=WAYPOINT_REACHED)
    rate = setup.sim_cfg.rate
    sample_every = int(round(RECOVERY_SAMPLE_S * rate))
    last_disturbance, next_disturbance = -1.0, every
    out = {"position": [], "angle": [], "since": []}
    for frame in range(int(round(seconds * rate))):
        if disturbance != "undisturbed" and loop.t >= next_disturbance:
            next_disturbance += every
            last_disturbance = loop.t
            if disturbance == "collision":
                loop.sim.collide(hold)
            else:
                loop.sim.kidnap()
        command = follower.command(loop.est_pose)
        loop.step(command)
        if frame % sample_every == 0:
            e_pos, e_ang = loop.estimate_error()
            out["position"].append(e_pos)
            out["angle"].append(e_ang)
            out["since"].append(loop.t - last_disturbance if last_disturbance >= 0 else -1.0)
    return out
