"""Motion update: move every particle by a robot-frame odometry increment plus
noise (eq. 1, h' ~ p(h' | h, a)). Pure functions of arrays."""

import math

import numpy as np

from onboard.angles import wrap_angle, wrap_angle_in_place, wrap_one


def motion_sigmas(dx, dy, dtheta, dt, noise):
    """Standard deviations (translation m, rotation rad) of one increment: the
    variances grow linearly with the distance walked, the angle turned and the time
    taken (`MotionNoise`'s densities), so that they add up over records to the same
    spread whatever the record rate."""
    trans = math.hypot(dx, dy)
    rot = abs(dtheta)
    dt = max(dt, 0.0)
    sigma_t = math.sqrt(noise.trans_per_metre ** 2 * trans + noise.trans_per_radian ** 2 * rot
                        + noise.trans_per_second ** 2 * dt)
    sigma_r = math.sqrt(noise.rot_per_radian ** 2 * rot + noise.rot_per_metre ** 2 * trans
                        + noise.rot_per_second ** 2 * dt)
    return sigma_t, sigma_r


def compose(x, y, theta, dx, dy, dtheta, wrap=wrap_angle):
    """A robot-frame increment (dx forward, dy left, m; dtheta CCW, rad) applied to
    pose(s) at the mid-point heading (exact for a constant-curvature step), the
    deterministic part of eq. 1. Scalars or arrays; returns (x, y, theta)."""
    mid = theta + 0.5 * dtheta
    c, s = np.cos(mid), np.sin(mid)
    return x + (c * dx - s * dy), y + (s * dx + c * dy), wrap(theta + dtheta)


def compose_one(x, y, theta, dx, dy, dtheta):
    """`compose` for one pose (floats), in plain Python math: theta wrapped to [-pi, pi)."""
    mid = theta + 0.5 * dtheta
    c, s = math.cos(mid), math.sin(mid)
    return x + (c * dx - s * dy), y + (s * dx + c * dy), wrap_one(theta + dtheta)


def sample_motion(pose, dx, dy, dtheta, dt, noise, rng):
    """Apply a noisy robot-frame increment to `pose` (3, N) = (x, y, theta) in place.

    dx forward, dy left (m), dtheta CCW (rad), dt the time it took (s).
    Each particle draws its own increment; it is composed in the particle's frame
    at the mid-point heading (exact for a constant-curvature step): `compose`,
    written in place over the draws' buffer.
    """
    sigma_t, sigma_r = motion_sigmas(dx, dy, dtheta, dt, noise)
    e = rng.standard_normal((3, pose.shape[1]))
    ldx, ldy, ldt = e  # each particle's increment (eq. 1's a plus noise)
    ldx *= sigma_t
    ldx += dx
    ldy *= sigma_t
    ldy += dy
    ldt *= sigma_r
    ldt += dtheta
    x, y, theta = pose
    mid = ldt * 0.5
    mid += theta
    c = np.cos(mid)
    s = np.sin(mid, out=mid)
    along, across = c * ldx, s * ldy
    along -= across
    x += along  # x + (c dx - s dy)
    np.multiply(s, ldx, out=along)
    np.multiply(c, ldy, out=across)
    along += across
    y += along  # y + (s dx + c dy)
    theta += ldt
    wrap_angle_in_place(theta)
    return pose
