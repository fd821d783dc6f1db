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
BEARING_SPAN = 2.0 * math.pi  # rad: where an outlier's bearing may fall (anywhere)
LOG_DISTANCE_SPAN = 2.0 * math.log(3.0)  # where an outlier's ln(d_meas / d_exp) falls: within a factor of 3 either way


def bearing_sigma(sensor) -> float:
    """The standard deviation (rad) of eq. 4's bearing similarity: exp(-sharpness (w / pi)^2)
    is exp(-w^2 / (2 sigma^2)) for sigma = pi / sqrt(2 sharpness) (the paper's 50: 18 deg)."""
    return math.pi / math.sqrt(2.0 * sensor.bearing_sharpness)


def sharpness_of(sigma: float) -> float:
    """Eq. 4's sharpness for a bearing standard deviation `sigma` (rad): the inverse of `bearing_sigma`."""
    return math.pi * math.pi / (2.0 * sigma * sigma)


def outlier_floor(sigma: float, span: float, rate: float) -> float:
    """The most a factor's normalized squared residual (residual / sigma)^2 counts, for a sensor
    whose readings are, with probability `rate`, unrelated to the pose (uniform over `span`,
    in the residual's units) and otherwise Gaussian with `sigma`: the mixture's log density
    relative to its peak levels off where the Gaussian falls to the outliers' density,
    at -2 ln(rate / (1 - rate) * sqrt(2 pi) sigma / span). inf for rate 0 (the paper's model)."""
    if rate <= 0.0:
        return math.inf
    floor = rate / (1.0 - rate) * math.sqrt(2.0 * math.pi) * sigma / span
    return max(-2.0 * math.log(min(floor, 1.0)), 0.0)


class ObservationRows(NamedTuple):
    """One frame's observations prepared for `rows_log_likelihood`: one row per
    candidate (landmark, observation) pair, sorted by observation (see
    `observation_likelihood`). Small arrays, built once per frame and used
    for the particle set and for any reseeded poses."""

    landmark_xy: np.ndarray  # (2, k, 1) m, field frame: each row's landmark
    bearing: np.ndarray  # (k, 1) rad, body frame: each row's measured bearing
    twice_log_distance: np.ndarray | None  # (k, 1) 2 ln(measured m), 0 where none; None: no distance term
    weights: np.ndarray  # (k,) or (2k,): each row's log-similarity factor x confidence x count (bearing rows first)
    check_weights: np.ndarray  # the same without the counts: each reading taken whole (`frame_agreement`)
    starts: np.ndarray | None  # where each observation's rows start, or None: one row per observation
    n_factors: int  # the similarities multiplied (a bearing per observation, a distance per ranged one)
    bearing_cap: float  # the most a bearing row's squared difference (rad^2) counts: the outlier floor (inf: none)
    distance_cap: float  # the most a distance row's squared (2 ln d_meas - ln d_exp^2) counts (inf: none)


def observation_rows(field_xy, cand_index, cand_obs, obs, sensor, use_distance, counts=None):
    """`ObservationRows` for observations (bearing, distance, confidence) (K,) of the
    field's landmarks `field_xy` (L, 2) m; `cand_index` / `cand_obs` as in
    `observation_likelihood`; `counts` (bearing, distance), (K,) each: how much of one
    independent reading each observation's bearing and distance are (`reading_counts`;
    None: whole ones). Each row's weight is its log similarity's factor times its
    confidence times its count; `check_weights` leave the counts out. Plain Python over
    the rows (a frame has a few): numpy's per-call cost would be most of it."""
    bearing, distance, confidence = (a.tolist() for a in obs)
    count_b, count_d = (a.tolist() for a in counts) if counts is not None else (None, None)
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
    sb, rate = bearing_sigma(sensor), sensor.outlier_rate
    bearing_cap = outlier_floor(sb, BEARING_SPAN, rate) * sb * sb
    # the distance row's term is (2 ln ratio)^2: (ln ratio / sigma)^2 times 4 sigma^2
    distance_cap = outlier_floor(sensor.distance_sigma, LOG_DISTANCE_SPAN, rate) * 4.0 * sensor.distance_sigma ** 2
    if n_ranged == 0:
        wd, twice_log_d, distance_cap = [], None, math.inf
    whole = np.array(wb + wd)
    if count_b is None:
        weights = whole
    else:
        cand = cand_obs.tolist()
        weights = np.array([w * count_b[o] for w, o in zip(wb, cand)]
                           + [w * count_d[o] for w, o in zip(wd, cand)])
    return ObservationRows(np.array([lx, ly])[:, :, None], np.array(b)[:, None],
                           None if twice_log_d is None else np.array(twice_log_d)[:, None], weights, whole, starts,
                           len(bearing) + n_ranged, bearing_cap, distance_cap)


def reading_counts(elapsed, correlation_time):
    """How much of one independent reading a landmark's reading is, `elapsed` s (array) after
    the previous reading of the same landmark, when the sensor's error persists with a
    correlation time `correlation_time` s (an AR(1) error, rho = exp(-elapsed / time)):
    n readings rho apart carry the information of n (1 - rho) / (1 + rho) independent ones,
    (1 - rho) / (1 + rho) = tanh(elapsed / (2 time)). 1 for a first reading (elapsed inf or
    unknown) or a correlation time of 0 (every reading independent: the paper's model)."""
    if correlation_time <= 0.0:
        return np.ones(len(elapsed))
    out = np.tanh(np.asarray(elapsed, float) * (0.5 / correlation_time))
    return np.where(np.asarray(elapsed) >= 0.0, out, 1.0)  # a clock that stepped back: nothing known


def _usable(d):
    """A distance to use: finite and positive (NaN: none)."""
    return math.isfinite(d) and d > 0


def rows_terms(pose, rows):
    """Each row's term for poses (3, N): the squared bearing difference (rad^2; eq. 4's w wrapped
    to [-pi, pi]), then, when ranged, the squared (2 ln d_meas - ln d_exp^2), each capped at the
    outlier floor. (k or 2k, N)."""
    k, n = rows.bearing.shape[0], pose.shape[1]
    ranged = rows.twice_log_distance is not None
    terms = np.empty((2 * k if ranged else k, n))  # k bearing rows, then k distance rows when ranged
    dxy = rows.landmark_xy - pose[:2, None, :]  # (2, k, N) m, field frame, particle to landmark
    w = np.arctan2(dxy[1], dxy[0], out=terms[:k])
    w -= pose[2]  # the expected body-frame bearing
    np.subtract(rows.bearing, w, out=w)
    wrap_angle_in_place(w)  # eq. 4's difference, wrapped to [-pi, pi]
    w *= w
    if rows.bearing_cap < math.inf:
        np.minimum(w, rows.bearing_cap, out=w)  # an outlier costs no more than the outliers' density says
    if ranged:
        # ln d_exp^2 from the squared distance: one log per element, no square root
        dxy *= dxy
        q = np.add(dxy[0], dxy[1], out=dxy[0])
        np.maximum(q, MIN_DISTANCE * MIN_DISTANCE, out=q)
        r = np.log(q, out=terms[k:])
        np.subtract(rows.twice_log_distance, r, out=r)
        r *= r
        if rows.distance_cap < math.inf:
            np.minimum(r, rows.distance_cap, out=r)
    return terms


def weighted_terms(rows, terms, weights):
    """log of eq. 5 from `rows_terms`: the weighted sum of the rows, the best row of each
    observation's look-alikes (`terms` is left as it was). (N,) log likelihoods."""
    if rows.starts is None:
        return np.dot(weights, terms)  # the weighted sum over the rows: one call
    scored = terms * weights[:, None]
    k = rows.bearing.shape[0]
    if rows.twice_log_distance is not None:
        scored = scored[:k] + scored[k:]  # each candidate's bearing and distance terms together
    return np.maximum.reduceat(scored, rows.starts, axis=0).sum(axis=0)


def rows_log_likelihood(pose, rows):
    """log of eq. 5 for poses (3, N): the weighted sum of each row's log similarity,
    the best row of each observation's look-alikes. (N,) log likelihoods."""
    return weighted_terms(rows, rows_terms(pose, rows), rows.weights)


def observation_likelihood(pose, field_xy, cand_index, cand_obs, obs, sensor, use_distance):
    """Eq. 5: p = product over the landmarks seen of their similarity, per particle:
    the bearing similarity (eq. 4: exp(-50 (w / pi)^2) for the measured-minus-expected
    bearing w wrapped to [-pi, pi], both of eq. 4's branches) and, with `use_distance`,
    the relative-error distance similarity exp(-0.5 (ln(d_meas / d_exp) / sigma)^2)
    (symmetric in ratio and scale-free, as similar-triangle distance errors are),
    each raised to its observation's confidence (1: the paper's model, 0: ignored).
    With `sensor.outlier_rate` > 0 each similarity levels off at the outlier floor
    (`outlier_floor`): one reading unrelated to the pose cannot rule a pose out.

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
