"""Pose estimates from a weighted particle set.

`weighted_estimate` is the weighted mean (circular for theta) and covariance;
`best_cluster_estimate` restricts it to the densest cluster so a cloud split
between two hypotheses reports one of them, not the midpoint.
"""

from dataclasses import dataclass

import numpy as np

from onboard.angles import wrap_angle_fast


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


def weighted_estimate(pose, w):
    """Weighted mean (circular mean of theta) and covariance of poses (3, N).
    Weights need not be normalised; all-zero weights count equally."""
    total = float(w.sum())
    if not np.isfinite(total) or total <= 0:
        w = np.ones_like(w)
        total = float(len(w))
    wn = w / total  # (not w * (1 / total): 1 / a subnormal total overflows)
    mx, my = pose[:2] @ wn
    mt = float(np.arctan2(np.sin(pose[2]) @ wn, np.cos(pose[2]) @ wn))
    d = pose - np.array([[mx], [my], [mt]])
    d[2] = wrap_angle_fast(d[2])
    cov = (d * wn) @ d.T
    return np.array([mx, my, mt]), cov


def best_cluster_estimate(pose, p, carpet, cfg, probabilities=True):
    """Estimate from the best cluster: bin particles on a grid of cfg.cluster_cell m,
    sum probability over every 3x3 block of cells, keep the particles of the best
    block, and take their weighted mean.

    confidence = (mean probability in the cluster) * (share of probability in it)
                 * exp(-position spread / cfg.confidence_spread):
    high only when the particles explain the observations and agree on one pose.
    With importance weights (`probabilities` False: p sums to 1 and says nothing
    by itself of how well the particles explain the data) the first factor is 1.
    """
    xmin, xmax, ymin, ymax = carpet
    cell = cfg.cluster_cell
    nx = int(np.ceil((xmax - xmin) / cell))
    ny = int(np.ceil((ymax - ymin) / cell))
    # Particles are on the carpet (ParticleFilter keeps them there), so only the
    # far edge needs clamping into the last cell.
    cells = ((pose[:2] - np.array([[xmin], [ymin]])) * (1.0 / cell)).astype(np.intp)
    np.minimum(cells, np.array([[nx - 1], [ny - 1]]), out=cells)
    # Cell ids on a grid padded by one empty cell on every side, so the 3x3 box
    # sums below need no edge cases.
    py = ny + 2
    cell_id = cells[0] * py + cells[1] + (py + 1)
    grid = np.bincount(cell_id, weights=p, minlength=(nx + 2) * py).reshape(nx + 2, py)
    # 3x3 box sum: block (i, j) covers padded cells i..i+2, j..j+2.
    rows = grid[:-2] + grid[1:-1] + grid[2:]
    block = rows[:, :-2] + rows[:, 1:-1] + rows[:, 2:]
    bi, bj = divmod(int(np.argmax(block)), ny)
    in_block = np.zeros((nx + 2, py), dtype=bool)
    in_block[bi : bi + 3, bj : bj + 3] = True
    member = in_block.ravel()[cell_id]
    pm = p[member]
    total = float(p.sum())
    mean, cov = weighted_estimate(pose[:, member], pm)
    n_member = len(pm)
    weight = float(block[bi, bj]) / total if total > 0 else n_member / len(p)
    spread = float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
    mean_p = (float(pm.sum()) / n_member if n_member else 0.0) if probabilities else 1.0
    confidence = min(1.0, max(0.0, mean_p * weight * float(np.exp(-spread / cfg.confidence_spread))))
    return Estimate(float(mean[0]), float(mean[1]), float(mean[2]), cov, confidence, weight)
