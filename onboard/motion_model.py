"""Motion update: move every particle by a robot-frame odometry increment plus
noise (eq. 1, h' ~ p(h' | h, a)). Pure functions of arrays."""

import math

import numpy as np

from onboard.angles import wrap_angle_fast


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
    mid = pose[2] + 0.5 * ldt
    c, s = np.cos(mid), np.sin(mid)
    pose[0] += c * ldx - s * ldy
    pose[1] += s * ldx + c * ldy
    pose[2] = wrap_angle_fast(pose[2] + ldt)
    return pose
