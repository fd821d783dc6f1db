"""Landmark sensor model: how well each particle explains the landmarks seen.

Observations are arrays over the K landmarks seen in one frame: `index` into
the field's landmarks, `bearing` (rad, body frame, CCW, 0 ahead), `distance`
(m, already corrected, NaN when unknown or unused) and `confidence` (0..1).

The per-particle work is done in log space: eq. 5's product of similarities,
each raised to its observation's confidence, is exp of a confidence-weighted
sum of their logs, so a frame costs one exp per particle instead of two exps
and a power per particle and landmark (tests/reference_models.py has the
product form, and tests/test_fast_paths.py checks the two agree).
"""

import math
from typing import NamedTuple

import numpy as np

from onboard.angles import wrap_angle_in_place

MIN_DISTANCE = 1e-6  # m: an expected distance is at least this (a particle on a landmark)


class ObservationRows(NamedTuple):
    """One frame's observations prepared for `rows_log_likelihood`: one row per
    candidate (landmark, observation) pair, sorted by observation (see
    `observation_likelihood`). Small arrays, built once per frame and used
    for the particle set and for any reseeded poses."""

    landmark_xy: np.ndarray  # (2, k, 1) m, field frame: each row's landmark
    bearing: np.ndarray  # (k, 1) rad, body frame: each row's measured bearing
    twice_log_distance: np.ndarray | None  # (k, 1) 2 ln(measured m), 0 where none; None: no distance term
    weights: np.ndarray  # (k,) or (2k,): each row's log-similarity factor x its confidence (bearing rows first)
    starts: np.ndarray | None  # where each observation's rows start, or None: one row per observation
    n_factors: int  # the similarities multiplied (a bearing per observation, a distance per ranged one)


def observation_rows(field_xy, cand_index, cand_obs, obs, sensor, use_distance):
    """`ObservationRows` for observations (bearing, distance, confidence) (K,) of the
    field's landmarks `field_xy` (L, 2) m; `cand_index` / `cand_obs` as in
    `observation_likelihood`. Plain Python over the rows (a frame has a few):
    numpy's per-call cost would be most of it."""
    bearing, distance, confidence = (a.tolist() for a in obs)
    bearing_weight = -sensor.bearing_sharpness / (np.pi * np.pi)  # eq. 4: log s = -50 (w / pi)^2
    # ln(d_meas / d_exp) = (2 ln d_meas - ln d_exp^2) / 2, so log s_d = -(2 ln d_meas - ln d_exp^2)^2 / (8 sigma^2)
    distance_weight = -0.125 / sensor.distance_sigma ** 2
    xy = field_xy.tolist()
    lx, ly, b, wb, twice_log_d, wd = [], [], [], [], [], []
    for i, o in zip(cand_index.tolist(), cand_obs.tolist()):
        lx.append(xy[i][0])
        ly.append(xy[i][1])
        b.append(bearing[o])
        wb.append(confidence[o] * bearing_weight)
        ranged = use_distance and _usable(distance[o])
        twice_log_d.append(2.0 * math.log(distance[o]) if ranged else 0.0)
        wd.append(confidence[o] * distance_weight if ranged else 0.0)
    n_ranged = sum(map(_usable, distance)) if use_distance else 0
    one_each = len(b) == len(bearing)  # no look-alikes: row i is observation i
    starts = None if one_each else np.flatnonzero(np.r_[True, cand_obs[1:] != cand_obs[:-1]])
    if n_ranged == 0:
        return ObservationRows(np.array([lx, ly])[:, :, None], np.array(b)[:, None], None, np.array(wb), starts,
                               len(bearing))
    return ObservationRows(np.array([lx, ly])[:, :, None], np.array(b)[:, None], np.array(twice_log_d)[:, None],
                           np.array(wb + wd), starts, len(bearing) + n_ranged)


def _usable(d):
    """A distance to use: finite and positive (NaN: none)."""
    return math.isfinite(d) and d > 0


def rows_log_likelihood(pose, rows):
    """log of eq. 5 for poses (3, N): the weighted sum of each row's log similarity,
    the best row of each observation's look-alikes. (N,) log likelihoods."""
    k, n = rows.bearing.shape[0], pose.shape[1]
    ranged = rows.twice_log_distance is not None
    terms = np.empty((2 * k if ranged else k, n))  # k bearing rows, then k distance rows when ranged
    dxy = rows.landmark_xy - pose[:2, None, :]  # (2, k, N) m, field frame, particle to landmark
    w = np.arctan2(dxy[1], dxy[0], out=terms[:k])
    w -= pose[2]  # the expected body-frame bearing
    np.subtract(rows.bearing, w, out=w)
    wrap_angle_in_place(w)  # eq. 4's difference, wrapped to [-pi, pi]
    w *= w
    if ranged:
        # ln d_exp^2 from the squared distance: one log per element, no square root
        dxy *= dxy
        q = np.add(dxy[0], dxy[1], out=dxy[0])
        np.maximum(q, MIN_DISTANCE * MIN_DISTANCE, out=q)
        r = np.log(q, out=terms[k:])
        np.subtract(rows.twice_log_distance, r, out=r)
        r *= r
    if rows.starts is None:
        return np.dot(rows.weights, terms)  # the weighted sum over the rows: one call
    terms *= rows.weights[:, None]
    if ranged:
        terms = terms[:k] + terms[k:]  # each candidate's bearing and distance terms together
    return np.maximum.reduceat(terms, rows.starts, axis=0).sum(axis=0)


def observation_likelihood(pose, field_xy, cand_index, cand_obs, obs, sensor, use_distance):
    """Eq. 5: p = product over the landmarks seen of their similarity, per particle:
    the bearing similarity (eq. 4: exp(-50 (w / pi)^2) for the measured-minus-expected
    bearing w wrapped to [-pi, pi], both of eq. 4's branches) and, with `use_distance`,
    the relative-error distance similarity exp(-0.5 (ln(d_meas / d_exp) / sigma)^2)
    (symmetric in ratio and scale-free, as similar-triangle distance errors are),
    each raised to its observation's confidence (1: the paper's model, 0: ignored).

    `cand_index` / `cand_obs` list candidate (landmark, observation) pairs sorted
    by observation: one per observation of a unique landmark, one per look-alike
    for a non-unique one, which scores its best look-alike (a confidence is >= 0,
    so the best before or after weighting is the same).
    Returns the (N,) likelihoods and the number of factors multiplied."""
    rows = observation_rows(field_xy, cand_index, cand_obs, obs, sensor, use_distance)
    return rows_likelihood(pose, rows), rows.n_factors


def rows_likelihood(pose, rows):
    """Eq. 5's likelihoods (N,) of poses (3, N) for one frame's `ObservationRows`."""
    log_p = rows_log_likelihood(pose, rows)
    return np.exp(log_p, out=log_p)
