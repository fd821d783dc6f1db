"""Motion update: move every particle by a robot-frame odometry increment plus
noise (eq. 1, h' ~ p(h' | h, a)). Pure functions of arrays."""

import math

import numpy as np

from onboard.angles import wrap_angle, wrap_angle_fast


def motion_sigmas(dx, dy, dtheta, dt, noise):
    """Standard deviations (translation m, rotation rad) of one increment.

    Grow linearly with the distance walked and the angle turned (the
    `MotionNoise` coefficients) plus a diffusion floor growing with sqrt(dt).
    """
    trans = math.hypot(dx, dy)
    rot = abs(dtheta)
    root_dt = math.sqrt(max(dt, 0.0))
    sigma_t = noise.trans_per_trans * trans + noise.trans_per_rot * rot + noise.trans_diffusion * root_dt
    sigma_r = noise.rot_per_rot * rot + noise.rot_per_trans * trans + noise.rot_diffusion * root_dt
    return sigma_t, sigma_r


def compose(x, y, theta, dx, dy, dtheta, wrap=wrap_angle):
    """A robot-frame increment (dx forward, dy left, m; dtheta CCW, rad) applied to
    pose(s) at the mid-point heading (exact for a constant-curvature step), the
    deterministic part of eq. 1. Scalars or arrays; returns (x, y, theta)."""
    mid = theta + 0.5 * dtheta
    c, s = np.cos(mid), np.sin(mid)
    return x + (c * dx - s * dy), y + (s * dx + c * dy), wrap(theta + dtheta)


def sample_motion(pose, dx, dy, dtheta, dt, noise, rng):
    """Apply a noisy robot-frame increment to `pose` (3, N) = (x, y, theta) in place.

    dx forward, dy left (m), dtheta CCW (rad), dt the time it took (s).
    Each particle draws its own increment; it is composed in the particle's frame
    at the mid-point heading (exact for a constant-curvature step).
    """
    sigma_t, sigma_r = motion_sigmas(dx, dy, dtheta, dt, noise)
    e = rng.standard_normal((3, pose.shape[1]))
    ldx = dx + sigma_t * e[0]
    ldy = dy + sigma_t * e[1]
    ldt = dtheta + sigma_r * e[2]
    pose[0], pose[1], pose[2] = compose(pose[0], pose[1], pose[2], ldx, ldy, ldt, wrap_angle_fast)
    return pose
