"""Pose estimates from a weighted particle set.

`weighted_estimate` is the weighted mean (circular for theta) and covariance;
`best_cluster_estimate` restricts it to the densest cluster so a cloud split
between two hypotheses reports one of them, not the midpoint. (It is computed
after every sensor update: it is written for few numpy calls;
tests/reference_models.py has the plain form.) `carried_estimate` moves an
estimate by odometry between updates.
"""

import functools
import math
from dataclasses import dataclass

import numpy as np

from onboard.angles import wrap_angle_in_place
from onboard.filter.motion_model import compose_one


@dataclass(frozen=True)
class Estimate:
    """x, y (m, field frame), theta (rad); cov the 3x3 covariance of (x, y, theta);
    confidence in [0, 1]; weight the share of probability in the reported cluster."""

    x: float
    y: float
    theta: float
    cov: np.ndarray
    confidence: float
    weight: float


def carried_estimate(est, dx, dy, dtheta, carpet, growth=None):
    """`est` moved by a robot-frame odometry increment (dx, dy m, dtheta rad; the
    motion model's deterministic part, eq. 1) and kept on the carpet (xmin, xmax,
    ymin, ymax): the estimate between sensor updates, as AMCL's is the last
    update's carried by odometry. `growth` (sigma_t m, sigma_r rad, confidence_spread m):
    the increment's noise (motion_model.motion_sigmas), and the covariance grows by it
    as an EKF's prediction does (cov' = G cov G^T + V diag(st^2, st^2, sr^2) V^T, linearized
    at the mid-point heading), its confidence falling with the spread as the estimate's
    does; None keeps the update's covariance and confidence. The weight is the update's."""
    x, y, theta = compose_one(est.x, est.y, est.theta, dx, dy, dtheta)
    cov, confidence = est.cov, est.confidence
    if growth is not None:
        sigma_t, sigma_r, confidence_spread = growth
        mid = est.theta + 0.5 * dtheta
        c, s = math.cos(mid), math.sin(mid)
        ax, ay = -s * dx - c * dy, c * dx - s * dy  # d(x, y) / d(theta)
        g = np.array([[1.0, 0.0, ax], [0.0, 1.0, ay], [0.0, 0.0, 1.0]])
        v = np.array([[c, -s, 0.5 * ax], [s, c, 0.5 * ay], [0.0, 0.0, 1.0]])
        cov = g @ cov @ g.T + (v * np.array([sigma_t * sigma_t, sigma_t * sigma_t, sigma_r * sigma_r])) @ v.T
        before = math.sqrt(max(float(est.cov[0, 0] + est.cov[1, 1]), 0.0))
        after = math.sqrt(max(float(cov[0, 0] + cov[1, 1]), 0.0))
        grew = after - before
        if grew > 0.0:  # (the shear of a turn can shrink x and y a little: no more confident for it)
            confidence *= math.exp(-min(grew / confidence_spread, 700.0))
    return Estimate(min(max(x, carpet[0]), carpet[1]), min(max(y, carpet[2]), carpet[3]), theta, cov,
                    confidence, est.weight)


def weighted_estimate(pose, w):
    """Weighted mean (circular mean of theta) and covariance of poses (3, N).
    Weights need not be normalised; all-zero weights count equally."""
    mean, cov = _weighted_moments(pose, w, float(w.sum()))
    return np.array(mean), cov


def _weighted_moments(pose, w, total):
    """`weighted_estimate` with the weights' sum given: ((x, y, theta) floats, cov (3, 3))."""
    if not math.isfinite(total) or total <= 0:
        w = np.ones_like(w)
        total = float(len(w))
    wn = w / total  # (not w * (1 / total): 1 / a subnormal total overflows)
    mean = np.dot(pose, wn)  # x and y; theta's is replaced by the circular mean
    theta = pose[2]
    mean[2] = math.atan2(np.dot(np.sin(theta), wn), np.dot(np.cos(theta), wn))
    d = pose - mean[:, None]  # deviations from the mean, theta's wrapped
    wrap_angle_in_place(d[2])
    return tuple(mean.tolist()), np.dot(d * wn, d.T)


@functools.lru_cache(maxsize=16)
def _cluster_grid(carpet, cell):
    """The cluster grid over the carpet (xmin, xmax, ymin, ymax), cells of `cell` m:
    (nx, ny, origin (2, 1) m, last cell (2, 1), cell-id weights (2,)); the ids are
    on a grid padded by one empty cell on every side (rows of ny + 2)."""
    xmin, xmax, ymin, ymax = (float(v) for v in carpet)
    nx = int(math.ceil((xmax - xmin) / cell))
    ny = int(math.ceil((ymax - ymin) / cell))
    arrays = np.array([[xmin], [ymin]]), np.array([[nx - 1], [ny - 1]], np.intp), np.array([ny + 2, 1], np.intp)
    for a in arrays:
        a.setflags(write=False)  # cached, shared by every call
    return (nx, ny, *arrays)


def best_cluster(pose, p, carpet, cell):
    """The best cluster of poses (3, N) with probabilities p: bin them on a grid of
    `cell` m over the carpet (xmin, xmax, ymin, ymax), sum p over every 3x3 block
    of cells and take the (first) block with the most. Returns the members'
    indices, or None when every particle is a member (the usual case once
    converged)."""
    nx, ny, origin, last, id_weights = _cluster_grid(tuple(carpet), cell)
    py = ny + 2
    # Particles are on the carpet (ParticleFilter keeps them there), so only the
    # far edge needs clamping into the last cell.
    cells = ((pose[:2] - origin) * (1.0 / cell)).astype(np.intp)
    np.minimum(cells, last, out=cells)
    cell_id = np.dot(id_weights, cells)
    cell_id += py + 1  # on the padded grid, so the 3x3 box sums need no edge cases
    grid = np.bincount(cell_id, weights=p, minlength=(nx + 2) * py).reshape(nx + 2, py)
    rows = grid[:-2] + grid[1:-1]
    rows += grid[2:]
    block = rows[:, :-2] + rows[:, 1:-1]
    block += rows[:, 2:]  # block (i, j) covers padded cells i..i+2, j..j+2
    bi, bj = divmod(int(block.argmax()), ny)
    in_block = np.zeros((nx + 2, py), dtype=bool)
    in_block[bi : bi + 3, bj : bj + 3] = True
    member = in_block.ravel().take(cell_id)
    return None if member.all() else np.flatnonzero(member)


def best_cluster_estimate(pose, p, carpet, cfg, probabilities=True):
    """Estimate from the best cluster (`best_cluster`, cells of cfg.cluster_cell m):
    the weighted mean of its particles.

    confidence = (mean probability in the cluster) * (share of probability in it)
                 * exp(-position spread / cfg.confidence_spread):
    high only when the particles explain the observations and agree on one pose.
    With importance weights (`probabilities` False: p sums to 1 and says nothing
    by itself of how well the particles explain the data) the first factor is 1.
    """
    members = best_cluster(pose, p, carpet, cfg.cluster_cell)
    total = float(p.sum())
    if members is None:
        pm, in_cluster = p, total
    else:
        pose, pm = pose.take(members, axis=1), p.take(members)
        in_cluster = float(pm.sum())
    (x, y, theta), cov = _weighted_moments(pose, pm, in_cluster)
    n_member = len(pm)
    weight = in_cluster / total if total > 0 else n_member / len(p)
    spread = math.sqrt(max(float(cov[0, 0] + cov[1, 1]), 0.0))
    mean_p = (in_cluster / n_member if n_member else 0.0) if probabilities else 1.0
    confidence = min(1.0, max(0.0, mean_p * weight * math.exp(-spread / cfg.confidence_spread)))
    return Estimate(x, y, theta, cov, confidence, weight)
