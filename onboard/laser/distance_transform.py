"""Exact Euclidean distance transform of a binary grid, numpy only.

Separable, as in Meijster et al.: first, for every cell, the distance along
its column to the nearest obstacle cell (two vectorized scans, forward and
backward, with running maxima of obstacle indices); then, along each row,
d(x) = min over x' of ((x - x')^2 + g(x')^2), evaluated for all x and x' at
once per block of rows (a min-plus product). Cost O(H W^2) for an H x W grid,
no Python loop over cells: fine for the corridor and field maps here (a
1000 x 1000 map takes seconds, once, and is cached beside the map).
"""

import numpy as np

BLOCK_ELEMENTS = 4_000_000  # rows are processed in blocks of about this many (x, x') pairs


def column_distances(obstacle):
    """(H, W) cells to the nearest obstacle in the same column (inf where the column has none)."""
    h, w = obstacle.shape
    idx = np.arange(h)[:, None].repeat(w, axis=1)
    big = np.float64(1e18)
    above = np.where(obstacle, idx, -big)
    above = np.maximum.accumulate(above, axis=0)  # index of the nearest obstacle at or above each cell
    below = np.where(obstacle, idx, big)
    below = np.minimum.accumulate(below[::-1], axis=0)[::-1]  # ... at or below
    d = np.minimum(idx - above, below - idx).astype(float)
    d[d > h] = np.inf
    return d


def distance_transform(obstacle):
    """(H, W) Euclidean distance (in cells) from every cell to the nearest True cell;
    inf everywhere when there is none."""
    obstacle = np.asarray(obstacle, bool)
    h, w = obstacle.shape
    g2 = column_distances(obstacle) ** 2
    x = np.arange(w, dtype=float)
    dx2 = (x[:, None] - x[None, :]) ** 2  # (x, x')
    out = np.empty((h, w))
    rows = max(1, BLOCK_ELEMENTS // max(w * w, 1))
    for r0 in range(0, h, rows):  # blocks of rows, each a vectorized min-plus product
        block = g2[r0:r0 + rows]  # (R, W) over x'
        out[r0:r0 + rows] = np.min(block[:, None, :] + dx2[None, :, :], axis=2)
    return np.sqrt(out)
