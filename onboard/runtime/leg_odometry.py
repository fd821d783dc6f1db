"""Odometry from leg joint angles, for controllers that report joints but no
walk-engine odometry.

Each leg has three joints (ERS-7 style), named `<leg>_1` (rotator: pitch at
the hip), `<leg>_2` (abductor: roll, positive outward), `<leg>_3` (knee:
pitch), legs `lf`, `rf`, `lh`, `rh` (left/right, front/hind). Pitch angles are
positive when they swing the foot forward (+x). At zero angles the leg hangs
straight down. Body frame: x forward, y left, z up, origin between the hips.

Per joint sample: forward kinematics gives each foot's position (eq. FK
below); the feet on the ground are those whose paw contact (`<leg>_contact`
> 0.5) says so or, without contacts, those within `stance_tolerance` of the
lowest foot.
Feet on the ground in two successive samples are fixed in the world, so the
body's planar motion between the samples is the rigid 2-D transform that
maps the later foot positions onto the earlier ones (least squares; with one
shared foot, translation only).
"""

import math
from dataclasses import dataclass

import numpy as np

from onboard.angles import wrap_angle

LEGS = ("lf", "rf", "lh", "rh")
_SIDE = np.array([1.0, -1.0, 1.0, -1.0])  # +1 left, -1 right: the abductor's outward sign


@dataclass(frozen=True)
class LegGeometry:
    """Leg dimensions (m). Defaults: approximate Sony ERS-7 figures (hips 130 mm
    apart fore-aft and 125 mm across, thigh 69.5 mm, shank 76.4 mm); measure your
    robot's and put them in its TOML file."""

    hip_x: float = 0.065  # front hips at +hip_x, hind hips at -hip_x
    hip_y: float = 0.0625  # left hips at +hip_y, right at -hip_y
    upper: float = 0.0695  # hip to knee
    lower: float = 0.0764  # knee to foot
    stance_tolerance: float = 0.008  # m above the lowest foot still counts as on the ground

    def validate(self):
        for name in ("hip_x", "hip_y", "upper", "lower", "stance_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")

    def hips(self):
        """(4, 3) hip positions in the body frame, in LEGS order."""
        return np.array([[self.hip_x, self.hip_y, 0.0], [self.hip_x, -self.hip_y, 0.0],
                         [-self.hip_x, self.hip_y, 0.0], [-self.hip_x, -self.hip_y, 0.0]])


def joint_names():
    return [f"{leg}_{k}" for leg in LEGS for k in (1, 2, 3)]


def foot_positions(angles, geo: LegGeometry):
    """FK: (4, 3) joint angles (rotator, abductor, knee) rad -> (4, 3) feet, body frame (m).
    foot = hip + Ry(j1) Rx(side * j2) [(0, 0, -upper) + Ry(j3) (0, 0, -lower)]"""
    j1, j2, j3 = angles[:, 0], _SIDE * angles[:, 1], angles[:, 2]
    ux = geo.lower * np.sin(j3)  # the leg in the thigh's frame (x, 0, z)
    uz = -geo.upper - geo.lower * np.cos(j3)
    wy, wz = -uz * np.sin(j2), uz * np.cos(j2)  # after the abductor's roll
    x = ux * np.cos(j1) - wz * np.sin(j1)  # after the rotator's pitch
    z = ux * np.sin(j1) + wz * np.cos(j1)
    return geo.hips() + np.stack([x, wy, z], axis=1)


def leg_angles(feet, geo: LegGeometry):
    """Inverse of `foot_positions` (knee angle >= 0): (4, 3) feet -> (4, 3) joint angles.
    Feet out of reach are pulled in to the reachable shell."""
    p = feet - geo.hips()
    reach = np.linalg.norm(p, axis=1)
    lo, hi = abs(geo.upper - geo.lower) + 1e-6, geo.upper + geo.lower - 1e-6
    p = p * (np.clip(reach, lo, hi) / np.maximum(reach, 1e-12))[:, None]
    cos3 = (np.sum(p * p, axis=1) - geo.upper**2 - geo.lower**2) / (2 * geo.upper * geo.lower)
    j3 = np.arccos(np.clip(cos3, -1.0, 1.0))
    ux, uz = geo.lower * np.sin(j3), -geo.upper - geo.lower * np.cos(j3)
    j2 = np.arcsin(np.clip(p[:, 1] / -uz, -1.0, 1.0))
    wz = uz * np.cos(j2)
    j1 = np.arctan2(p[:, 2], p[:, 0]) - np.arctan2(wz, ux)
    return np.stack([wrap_angle(j1), _SIDE * j2, j3], axis=1)


def rigid_motion_2d(before, after):
    """Body motion (dx, dy, dtheta) between two samples, in the earlier body frame,
    from ground-fixed points seen at `before` (K, 2) and `after` (K, 2):
    the least-squares rotation R and shift t with before ~ R after + t."""
    if len(before) == 1:
        d = before[0] - after[0]
        return float(d[0]), float(d[1]), 0.0
    a, b = before - before.mean(axis=0), after - after.mean(axis=0)
    theta = math.atan2(float(np.sum(b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0])), float(np.sum(b * a)))
    c, s = math.cos(theta), math.sin(theta)
    t = before.mean(axis=0) - np.array([c * after[:, 0].mean() - s * after[:, 1].mean(),
                                        s * after[:, 0].mean() + c * after[:, 1].mean()])
    return float(t[0]), float(t[1]), theta


class LegOdometry:
    """`update(joints)` with one joint sample (dict name -> rad) returns the body's
    motion since the previous sample, or None when it cannot tell (the first
    sample, a missing joint, no foot on the ground in both samples)."""

    def __init__(self, geo: LegGeometry = LegGeometry()):
        self.geo = geo
        self.names = joint_names()
        self._feet = None
        self._stance = None
        self.unusable = 0

    def update(self, joints):
        try:
            angles = np.array([float(joints[n]) for n in self.names]).reshape(4, 3)
        except (KeyError, TypeError, ValueError):
            self.unusable += 1
            return None
        if not np.all(np.isfinite(angles)):
            self.unusable += 1
            return None
        feet = foot_positions(angles, self.geo)
        contacts = [joints.get(f"{leg}_contact") for leg in LEGS]
        if all(isinstance(c, (int, float)) for c in contacts):  # paw switches, where the robot has them
            stance = np.array(contacts, dtype=float) > 0.5
        else:
            stance = feet[:, 2] <= feet[:, 2].min() + self.geo.stance_tolerance
        prev_feet, prev_stance = self._feet, self._stance
        self._feet, self._stance = feet, stance
        if prev_feet is None:
            return None
        both = stance & prev_stance
        if not both.any():
            self.unusable += 1
            return None
        return rigid_motion_2d(prev_feet[both, :2], feet[both, :2])
