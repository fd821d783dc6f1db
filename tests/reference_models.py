"""Plain reference implementations of the filter's optimised hot paths.

These are the straightforward forms the on-board code had before it was
tuned for instruction count (issue 21, from commit 9cbacaa): one numpy
expression per equation, no buffers, no shortcuts. tests/test_fast_paths.py
checks that the optimised functions give the same numbers on seeded inputs
(to 1e-12, or exactly where the result is an integer), including every
shortcut that skips work.
"""

import numpy as np

from onboard.angles import wrap_angle, wrap_angle_fast
from onboard.landmarks.landmark_history import expired
from onboard.landmarks.sensor_model import (BEARING_SPAN, LOG_DISTANCE_SPAN, MIN_DISTANCE, bearing_sigma,
                                            outlier_floor)


def bearing_similarity(measured, expected, sharpness=50.0):
    """Eq. 4: s = exp(-50 w^2) if w < 1 else exp(-50 (2 - w)^2), w = |a_meas - a_exp| / pi
    with the difference in [0, 2 pi). Both branches are exp(-50 (d / pi)^2) for the
    difference d wrapped to [-pi, pi], which is what is computed."""
    w = wrap_angle_fast(measured - expected)
    return np.exp((-sharpness / (np.pi * np.pi)) * (w * w))


def distance_similarity(measured, expected, sigma_rel):
    """The relative-error distance similarity: exp(-0.5 (ln(d_meas / d_exp) / sigma_rel)^2)."""
    r = np.log(measured / np.maximum(expected, MIN_DISTANCE)) / sigma_rel
    return np.exp(-0.5 * r * r)


def expected_bearing_distance(pose, landmark_xy):
    """Bearing (rad, body frame) and distance (m) of each landmark (K, 2) from each
    particle pose (3, N): two (K, N) arrays."""
    ddx = landmark_xy[:, 0:1] - pose[0]
    ddy = landmark_xy[:, 1:2] - pose[1]
    return np.arctan2(ddy, ddx) - pose[2], np.hypot(ddx, ddy)


def observation_likelihood(pose, field_xy, cand_index, cand_obs, obs, sensor, use_distance):
    """Eq. 5 as a product of eq. 4's similarities (and the distance similarity),
    each raised to its observation's confidence, the best over look-alikes."""
    bearing, distance, confidence = obs
    exp_b, exp_d = expected_bearing_distance(pose, field_xy[cand_index])
    # each similarity levels off at the outlier floor: exp(-q / 2) for outlier_floor's q
    floor_b = np.exp(-0.5 * outlier_floor(bearing_sigma(sensor), BEARING_SPAN, sensor.outlier_rate))
    floor_d = np.exp(-0.5 * outlier_floor(sensor.distance_sigma, LOG_DISTANCE_SPAN, sensor.outlier_rate))
    s = np.maximum(bearing_similarity(bearing[cand_obs, None], exp_b, sensor.bearing_sharpness), floor_b)
    n_factors = len(bearing)
    if use_distance:
        has_d = np.isfinite(distance[cand_obs])
        if has_d.any():
            d = np.where(has_d, distance[cand_obs], 1.0)[:, None]
            s_d = np.maximum(distance_similarity(d, exp_d, sensor.distance_sigma), floor_d)
            s = s * np.where(has_d[:, None], s_d, 1.0)
            n_factors += int(np.isfinite(distance).sum())
    if len(cand_obs) != len(bearing):
        starts = np.flatnonzero(np.r_[True, cand_obs[1:] != cand_obs[:-1]])
        s = np.maximum.reduceat(s, starts, axis=0)
    return np.prod(s ** confidence[:, None], axis=0), n_factors


def compose(x, y, theta, dx, dy, dtheta):
    """A robot-frame increment applied at the mid-point heading (eq. 1's deterministic part)."""
    mid = theta + 0.5 * dtheta
    c, s = np.cos(mid), np.sin(mid)
    return x + (c * dx - s * dy), y + (s * dx + c * dy), wrap_angle_fast(theta + dtheta)


def sample_motion(pose, dx, dy, dtheta, sigma_t, sigma_r, e):
    """Eq. 1 with the standard normal draws `e` (3, N) given: a new (3, N) pose array."""
    x, y, t = compose(pose[0], pose[1], pose[2], dx + sigma_t * e[0], dy + sigma_t * e[1], dtheta + sigma_r * e[2])
    return np.stack([x, y, t])


def low_variance_resample(weights, u0, m=None):
    """Eq. 3 by searchsorted, with the draw u0 in [0, 1) given."""
    n = len(weights)
    m = n if m is None else m
    c = np.cumsum(weights)
    total = c[-1]
    if not np.isfinite(total) or total <= 0:
        return np.arange(m) % n
    u = (u0 + np.arange(m)) * (total / m)
    return np.minimum(np.searchsorted(c, u, side="right"), n - 1)


def weighted_estimate(pose, w):
    """Weighted mean (circular for theta) and covariance of poses (3, N)."""
    total = float(w.sum())
    if not np.isfinite(total) or total <= 0:
        w = np.ones_like(w)
        total = float(len(w))
    wn = w / total
    mx, my = pose[:2] @ wn
    mt = float(np.arctan2(np.sin(pose[2]) @ wn, np.cos(pose[2]) @ wn))
    d = pose - np.array([[mx], [my], [mt]])
    d[2] = wrap_angle_fast(d[2])
    return np.array([mx, my, mt]), (d * wn) @ d.T


def best_cluster(pose, p, carpet, cell):
    """(member mask, block probability) of the best 3x3 block of cells."""
    xmin, xmax, ymin, ymax = carpet
    nx = int(np.ceil((xmax - xmin) / cell))
    ny = int(np.ceil((ymax - ymin) / cell))
    cells = ((pose[:2] - np.array([[xmin], [ymin]])) * (1.0 / cell)).astype(np.intp)
    np.minimum(cells, np.array([[nx - 1], [ny - 1]]), out=cells)
    py = ny + 2
    cell_id = cells[0] * py + cells[1] + (py + 1)
    grid = np.bincount(cell_id, weights=p, minlength=(nx + 2) * py).reshape(nx + 2, py)
    rows = grid[:-2] + grid[1:-1] + grid[2:]
    block = rows[:, :-2] + rows[:, 1:-1] + rows[:, 2:]
    bi, bj = divmod(int(np.argmax(block)), ny)
    in_block = np.zeros((nx + 2, py), dtype=bool)
    in_block[bi : bi + 3, bj : bj + 3] = True
    return in_block.ravel()[cell_id], float(block[bi, bj])


def merge_observations(index, px, py, conf, n_landmarks):
    """Eq. 9 with bearings averaged through arctan2 / cos / sin."""
    count = np.bincount(index, minlength=n_landmarks)
    psum = np.bincount(index, weights=conf, minlength=n_landmarks)
    seen = np.flatnonzero(psum > 0)
    d = np.hypot(px, py)
    o = np.arctan2(py, px)
    dsum = np.bincount(index, weights=conf * d, minlength=n_landmarks)
    csum = np.bincount(index, weights=conf * np.cos(o), minlength=n_landmarks)
    ssum = np.bincount(index, weights=conf * np.sin(o), minlength=n_landmarks)
    return seen, dsum[seen] / psum[seen], np.arctan2(ssum[seen], csum[seen]), psum[seen] / count[seen]


def shift_vectors(px, py, dx, dy, dtheta):
    """Eqs. 7-8."""
    c, s = np.cos(dtheta), np.sin(dtheta)
    ux, uy = px - dx, py - dy
    return c * ux + s * uy, -s * ux + c * uy


class LandmarkHistory:
    """The landmark history as eqs. 7-10 say it: every stored vector shifted by every
    increment, travel and turn accumulated per entry; no shortcuts."""

    def __init__(self, limits, n_landmarks):
        self.limits = limits
        self.n_landmarks = n_landmarks
        cap = limits.capacity
        self.valid = np.zeros(cap, dtype=bool)
        self.index = np.zeros(cap, dtype=np.intp)
        self.px = np.zeros(cap)
        self.py = np.zeros(cap)
        self.conf = np.zeros(cap)
        self.t = np.zeros(cap)
        self.travel = np.zeros(cap)
        self.turn = np.zeros(cap)

    def clear(self):
        self.valid[:] = False

    def __len__(self):
        return int(self.valid.sum())

    def move(self, dx, dy, dtheta):
        """The robot moved by a body-frame increment: shift every stored vector and
        accumulate the distance walked and angle turned since each observation."""
        self.px, self.py = shift_vectors(self.px, self.py, dx, dy, dtheta)
        self.travel += np.hypot(dx, dy)
        self.turn += abs(dtheta)

    def add(self, t, index, distance, bearing, confidence):
        """Store observations (arrays) with a distance; overwrite the oldest when full.
        A frame with more than the capacity keeps its most confident ones."""
        k = len(index)
        if k == 0:
            return
        if k > len(self.valid):
            keep = np.sort(np.argsort(-np.asarray(confidence), kind="stable")[: len(self.valid)])
            index, distance, bearing, confidence = (np.asarray(a)[keep] for a in (index, distance, bearing, confidence))
            k = len(keep)
        free = np.flatnonzero(~self.valid)
        if len(free) < k:
            oldest = np.argsort(np.where(self.valid, self.t, -np.inf))
            free = np.concatenate([free, oldest[len(free):]])
        slots = free[:k]
        self.valid[slots] = True
        self.index[slots] = index
        self.px[slots] = distance * np.cos(bearing)
        self.py[slots] = distance * np.sin(bearing)
        self.conf[slots] = confidence
        self.t[slots] = t
        self.travel[slots] = 0.0
        self.turn[slots] = 0.0

    def expire(self, t):
        """Drop what eq. 10 says is stale at time t."""
        self.valid &= ~expired(t - self.t, self.travel, self.turn, self.limits)

    def merged(self):
        """Eq. 9 over the stored observations: (landmarks, D, O, P)."""
        v = self.valid
        return merge_observations(self.index[v], self.px[v], self.py[v], self.conf[v], self.n_landmarks)


__all__ = ["bearing_similarity", "distance_similarity", "expected_bearing_distance", "observation_likelihood", "compose", "sample_motion", "low_variance_resample", "weighted_estimate",
           "best_cluster", "merge_observations", "shift_vectors", "wrap_angle",
           "LandmarkHistory"]
