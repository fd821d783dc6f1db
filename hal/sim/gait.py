"""A trot for the simulator: leg joint angles consistent with what the legs do.

Diagonal pairs (lf+rh, rf+lh) take turns: during one step (the simulator's
`step_period`) one pair stands and pushes, the other swings to its next
foothold. A standing foot moves in the body frame exactly opposite to the
legs' own motion (the walk the legs carry out, before the feet slip on the
carpet: slip moves the body without moving the joints, which is why joint
odometry still over-reports on a slippery floor). A swinging foot moves from
where it lifted off to its neutral spot shifted by half the step ahead, raised
by `lift`, and lands after `swing_fraction` of the step, so for the rest of it
all four feet are down (the next pair lifts only then). Standing still, all four feet stand at neutral.
Joint angles come from the feet by inverse kinematics (onboard.runtime.leg_odometry),
with encoder noise; `<leg>_contact` (1 standing, 0 swinging) stands for the
ERS-7's paw switches.
"""

import math

import numpy as np

from onboard.landmarks.landmark_history import shift_vectors
from onboard.runtime.leg_odometry import LEGS, LegGeometry, leg_angles

PAIRS = (np.array([True, False, False, True]), np.array([False, True, True, False]))  # lf+rh, rf+lh


class TrotGait:
    def __init__(self, geo=LegGeometry(), height=0.11, lift=0.02, swing_fraction=0.8, encoder_sigma=math.radians(0.2)):
        self.geo, self.height, self.lift, self.encoder_sigma = geo, height, lift, encoder_sigma
        self.swing_fraction = swing_fraction  # of a step spent in the air; the rest on four feet
        self.neutral = geo.hips().copy()
        self.neutral[:, 2] = -height
        self.feet = self.neutral.copy()  # body frame
        self.swing = np.zeros(4, bool)
        self._liftoff = self.feet.copy()
        self._target = self.feet.copy()
        self._pair = 0

    def new_step(self, step_displacement, walking):
        """A step begins: (dx, dy, dtheta) the legs will carry out over it."""
        self.feet[:, 2] = -self.height  # every foot is down between steps
        if not walking:
            self.swing[:] = False
            return
        self._pair = 1 - self._pair
        self.swing = PAIRS[self._pair].copy()
        dx, dy, dth = (0.5 * v for v in step_displacement)  # land half a step ahead of neutral
        c, s = math.cos(dth), math.sin(dth)
        ahead = self.neutral.copy()
        ahead[:, 0] = c * self.neutral[:, 0] - s * self.neutral[:, 1] + dx
        ahead[:, 1] = s * self.neutral[:, 0] + c * self.neutral[:, 1] + dy
        self._liftoff = self.feet.copy()
        self._target = ahead

    def advance(self, leg_motion, phase):
        """One frame: the legs moved the body by (dx, dy, dtheta) (body frame) and the
        step is `phase` (0..1) done. Standing feet move opposite; swinging feet arc."""
        st = ~self.swing
        self.feet[st, 0], self.feet[st, 1] = shift_vectors(self.feet[st, 0], self.feet[st, 1], *leg_motion)
        lo = self._liftoff  # where a swing began stays on the ground too
        lo[:, 0], lo[:, 1] = shift_vectors(lo[:, 0], lo[:, 1], *leg_motion)
        if self.swing.any():
            sw, phase = self.swing, min(max(phase / self.swing_fraction, 0.0), 1.0)
            if phase >= 1.0 - 1e-6:  # touch-down: four feet on the ground until the other pair lifts
                self.feet[sw] = self._target[sw]
                self.swing[:] = False
                return
            ease = 0.5 * (1.0 - math.cos(math.pi * phase))  # slow at lift-off and touch-down
            self.feet[sw, :2] = self._liftoff[sw, :2] + ease * (self._target[sw, :2] - self._liftoff[sw, :2])
            self.feet[sw, 2] = -self.height + self.lift * math.sqrt(max(math.sin(math.pi * phase), 0.0))  # up quickly

    def joints(self, rng):
        """The joint readings: {name: rad} with encoder noise."""
        angles = leg_angles(self.feet, self.geo)
        if self.encoder_sigma > 0:
            angles = angles + self.encoder_sigma * rng.standard_normal(angles.shape)
        joints = {f"{leg}_{k + 1}": float(angles[i, k]) for i, leg in enumerate(LEGS) for k in range(3)}
        joints.update({f"{leg}_contact": float(not self.swing[i]) for i, leg in enumerate(LEGS)})  # paw switches
        return joints

