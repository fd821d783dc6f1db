"""Landmark sensor model: how well each particle explains the landmarks seen.

Observations are arrays over the K landmarks seen in one frame: `index` into
the field's landmarks, `bearing` (rad, body frame, CCW, 0 ahead), `distance`
(m, already corrected, NaN when unknown or unused) and `confidence` (0..1).
"""

import numpy as np

from onboard.angles import wrap_angle_fast


def bearing_similarity(measured, expected, sharpness=50.0):
    """Eq. 4: s = exp(-50 w^2) if w < 1 else exp(-50 (2 - w)^2), w = |a_meas - a_exp| / pi
    with the difference in [0, 2 pi). Both branches are exp(-50 (d / pi)^2) for the
    difference d wrapped to [-pi, pi], which is what is computed."""
    w = wrap_angle_fast(measured - expected)
    return np.exp((-sharpness / (np.pi * np.pi)) * (w * w))


def distance_similarity(measured, expected, sigma_rel):
    """Relative-error distance similarity: exp(-0.5 (ln(d_meas / d_exp) / sigma_rel)^2).

    Symmetric in ratio (10 % short scores like 10 % long), scale-free, so one
    sigma serves near and far landmarks as similar-triangle errors do."""
    r = np.log(measured / np.maximum(expected, 1e-6)) / sigma_rel
    return np.exp(-0.5 * r * r)


def expected_bearing_distance(pose, landmark_xy):
    """Bearing (rad, body frame) and distance (m) of each landmark (K, 2) from each
    particle pose (3, N): two (K, N) arrays."""
    ddx = landmark_xy[:, 0:1] - pose[0]
    ddy = landmark_xy[:, 1:2] - pose[1]
    return np.arctan2(ddy, ddx) - pose[2], np.hypot(ddx, ddy)


def observation_likelihood(pose, field_xy, cand_index, cand_obs, obs, sensor, use_distance):
    """Eq. 5: p = product over the landmarks seen of their similarity, per particle.

    `cand_index` / `cand_obs` list candidate (landmark, observation) pairs sorted
    by observation: one per observation of a unique landmark, one per look-alike
    for a non-unique one, whose similarity is the best over its look-alikes.
    Each similarity is raised to the observation's confidence, so a confidence
    of 1 is the paper's model and 0 ignores the observation.
    Returns the (N,) likelihoods and the number of factors multiplied.
    """
    bearing, distance, confidence = obs
    exp_b, exp_d = expected_bearing_distance(pose, field_xy[cand_index])
    s = bearing_similarity(bearing[cand_obs, None], exp_b, sensor.bearing_sharpness)
    n_factors = len(bearing)
    if use_distance:
        has_d = np.isfinite(distance[cand_obs])
        if has_d.any():
            d = np.where(has_d, distance[cand_obs], 1.0)[:, None]
            sd = distance_similarity(d, exp_d, sensor.distance_sigma)
            s = s * np.where(has_d[:, None], sd, 1.0)
            n_factors += int(np.isfinite(distance).sum())
    if len(cand_obs) != len(bearing):
        starts = np.flatnonzero(np.r_[True, cand_obs[1:] != cand_obs[:-1]])
        s = np.maximum.reduceat(s, starts, axis=0)
    if np.all(confidence == 1.0):
        return np.prod(s, axis=0), n_factors
    return np.prod(s ** confidence[:, None], axis=0), n_factors
