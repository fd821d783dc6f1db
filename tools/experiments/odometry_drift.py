"""Dead reckoning on the simulator's trot: odometry from the leg joints
(onboard.runtime.leg_odometry) against what the legs did and against the truth, beside
the walk engine's command odometry. Used by `legged-mcl bench --legs` and the tests.

The course repeats four 5-s legs (forward, forward turning, sideways, standing).
Drift is measured per leg: each dead reckoning starts again from the truth at
the start of a leg, and its error at the end, summed over the legs, is divided
by the distance walked (errors of successive legs cannot cancel)."""

import math
from dataclasses import dataclass, field

import numpy as np

from hal.sim.simulator import Simulator
from onboard.angles import wrap_angle
from onboard.runtime.leg_odometry import LegGeometry, LegOdometry

COURSE = ((0.3, 0.0, 0.0), (0.25, 0.0, 0.5), (0.0, 0.15, -0.2), (0.0, 0.0, 0.0))  # m/s, m/s, rad/s
LEG_SECONDS = 5.0
SOURCES = ("joints", "walk_engine", "legs")


@dataclass
class DriftResult:
    walked: float = 0.0  # m the legs walked
    position: dict = field(default_factory=lambda: {s: 0.0 for s in SOURCES})  # summed end-of-leg error, m
    heading: dict = field(default_factory=lambda: {s: 0.0 for s in SOURCES})  # summed, rad
    against_legs: dict = field(default_factory=lambda: {s: [0.0, 0.0] for s in SOURCES})  # the same vs the legs
    unusable: int = 0  # joint samples that gave no motion

    def per_metre(self, source, reference="truth"):
        """(m, rad) of drift per metre walked of a source against the truth or the legs."""
        if reference == "truth":
            return self.position[source] / self.walked, self.heading[source] / self.walked
        p, h = self.against_legs[source]
        return p / self.walked, h / self.walked


def _compose(p, d):
    x, y, th = p
    dx, dy, dth = d
    return np.array([x + math.cos(th) * dx - math.sin(th) * dy, y + math.sin(th) * dx + math.cos(th) * dy, th + dth])


def _relative(pose, start):
    """`pose` (field frame) in the frame of `start`."""
    c, s = math.cos(start[2]), math.sin(start[2])
    dx, dy = pose[0] - start[0], pose[1] - start[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(pose[2] - start[2]))])


def _error(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1]), abs(float(wrap_angle(a[2] - b[2])))


def dead_reckon(field_, seconds=40.0, seed=3, use_contacts=True, geo=LegGeometry(), sim_cfg=None):
    kw = {} if sim_cfg is None else {"cfg": sim_cfg}
    sim = Simulator(field_, seed=seed, pose=(-1.5, -0.5, 0.3), **kw)
    odo = LegOdometry(geo)
    odo.update(sim.joints())
    result = DriftResult()
    per_leg = int(LEG_SECONDS * sim.cfg.rate)
    for k in range(int(seconds * sim.cfg.rate)):
        if k % per_leg == 0:  # a leg of the course begins: everyone starts from here
            start, track = sim.pose.copy(), {s: np.zeros(3) for s in SOURCES}
        command = COURSE[(k // per_leg) % len(COURSE)]
        track["walk_engine"] = _compose(track["walk_engine"], sim.step(*command))
        track["legs"] = _compose(track["legs"], sim.velocity * sim.dt)
        result.walked += math.hypot(*(sim.velocity[:2] * sim.dt))
        reading = sim.joints()
        if not use_contacts:
            reading = {n: v for n, v in reading.items() if not n.endswith("_contact")}
        d = odo.update(reading)
        if d is not None:
            track["joints"] = _compose(track["joints"], d)
        if (k + 1) % per_leg == 0:
            truth = _relative(sim.pose, start)
            for s in SOURCES:
                p, h = _error(track[s], truth)
                result.position[s] += p
                result.heading[s] += h
                p, h = _error(track[s], track["legs"])
                result.against_legs[s][0] += p
                result.against_legs[s][1] += h
    result.unusable = odo.unusable
    return result
