"""Pose arithmetic the importers share (map frame, m and rad)."""

import math

from onboard.angles import wrap_angle


def wrap(a):
    return float(wrap_angle(a))


def relative(p0, p1):
    """p1 seen from p0: (dx, dy, dtheta) in p0's frame (an odometry step)."""
    c, s = math.cos(p0[2]), math.sin(p0[2])
    ex, ey = p1[0] - p0[0], p1[1] - p0[1]
    return c * ex + s * ey, -s * ex + c * ey, wrap(p1[2] - p0[2])


def yaw(qx, qy, qz, qw):
    """The heading (rad) of a quaternion (rotation about z)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def monotonic(t, last, counts):
    """(t, new last): a clock that steps back is held at the last time, and counted."""
    if last is not None and t < last:
        counts["clock_steps_back"] += 1
        return last, last
    return t, t
