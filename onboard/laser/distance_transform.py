"""Exact Euclidean distance transform of a binary grid in linear time, numpy only.

Separable (Felzenszwalb and Huttenlocher, "Distance Transforms of Sampled
Functions", 2012): first, for every cell, the distance along its column to the
nearest obstacle cell (two vectorized scans with running maxima of obstacle
indices); then along each row the lower envelope of the parabolas
(x - q)^2 + g(q)^2 over the row's cells q (their Algorithm 1). The envelope is
built for all rows at once, one column q at a time, each row keeping its own
stack of parabolas; then read off for all rows, one column at a time. O(H W)
work in O(W) numpy steps of H elements: a 2048 x 2048 map takes about a
second. Float32 output (distances in cells are exact to 1e-7 relative).
"""

import numpy as np


def column_distances(obstacle):
    """(H, W) float32 cells to the nearest obstacle in the same column (inf where the column has
    none). Two running extrema, in place: two float32 arrays at a time (the peak memory matters
    on a 2048 x 2048 map)."""
    h, w = obstacle.shape
    idx = np.arange(h, dtype=np.float32)[:, None]
    up = np.where(obstacle, idx, np.float32(-np.inf))
    np.maximum.accumulate(up, axis=0, out=up)  # index of the nearest obstacle at or above each cell
    np.subtract(idx, up, out=up)
    down = np.where(obstacle, idx, np.float32(np.inf))[::-1]
    np.minimum.accumulate(down, axis=0, out=down)  # ... at or below (accumulated from the bottom)
    down = down[::-1]
    np.subtract(down, idx, out=down)
    return np.minimum(up, down, out=up)


READ_BLOCK_CELLS = 1 << 16  # the envelope is read for this many cells at a time (bounds the memory)


def _row_lower_envelope(f):
    """min over q of ((x - q)^2 + f[:, q]) for every row of f (H, W), f >= 0 or inf (FH eq. 3)."""
    h, w = f.shape
    finite = np.isfinite(f)
    # f(q) + q^2, the parabolas' constants: whole numbers below 2^24, exact in float32
    fq = np.where(finite, f, np.float32(0.0))
    fq += np.arange(w, dtype=np.float32) ** 2
    del f
    v = np.zeros(h * w, np.int16 if w <= 32767 else np.int32)  # per row r, v[r w + j]: the column of its j-th parabola
    z = np.full(h * (w + 1), np.inf)  # ... z[r (w + 1) + j]: where it begins (z[.., 0] = -inf)
    top = np.full(h, -1, np.intp)  # per row: the stack's top index (-1: empty)
    base_v, base_z = np.arange(h) * w, np.arange(h) * (w + 1)
    for q in range(w):  # push parabola q on every row where it is finite, popping those it hides
        live = np.flatnonzero(finite[:, q])
        if live.size == 0:
            continue
        f_q, t = fq[live, q], top[live]
        s = np.full(live.size, -np.inf)
        active = np.flatnonzero(t >= 0)
        while active.size:  # FH Algorithm 1, lines 5-8, for every row still popping
            r, tt = live[active], t[active]
            p = v[base_v[r] + tt]
            s_a = (f_q[active].astype(np.float64) - fq[r, p]) / (2.0 * (q - p))  # where parabola q crosses the top one
            s[active] = s_a
            pop = s_a <= z[base_z[r] + tt]  # ... left of where the top one begins: it is hidden
            active = active[pop]
            t[active] -= 1  # z[.., 0] is -inf: a stack never empties
        t += 1
        v[base_v[live] + t] = q
        z[base_z[live] + t] = np.where(t == 0, -np.inf, s)
        z[base_z[live] + t + 1] = np.inf
        top[live] = t
    # read the envelope: at x, each row's parabola is its last one beginning before x (one sorted search)
    z = z.reshape(h, w + 1)[:, :w]
    z[:, 0] = -1.0
    span = w + 2.0  # z is within [-1, w] where it matters: offset each row past the one before
    out = np.full((h, w), np.inf, np.float32)
    xs = np.arange(w, dtype=np.float64)
    block = max(1, READ_BLOCK_CELLS // max(w, 1))
    for r0 in range(0, h, block):
        rr = np.arange(r0, min(h, r0 + block))
        used = (np.arange(w) <= top[rr, None])  # each row's stack entries
        keys = (np.clip(z[rr], -1.0, w) + (rr * span)[:, None])[used]  # increasing along rows and across them
        cols = v.reshape(h, w)[rr][used]
        rows_of = np.repeat(rr, used.sum(axis=1))
        has = top[rr] >= 0
        queries = (xs[None, :] + (rr * span)[:, None])[has]
        k = np.searchsorted(keys, queries.ravel(), side="left") - 1
        p = cols[k].reshape(-1, w)
        out[rr[has]] = (xs[None, :] - p) ** 2 + (fq[rows_of[k], p.ravel()].reshape(-1, w).astype(np.float64)
                                                 - p.astype(np.float64) ** 2)
    return out


def distance_transform(obstacle):
    """(H, W) float32 Euclidean distance (in cells) from every cell to the nearest True cell;
    inf everywhere when there is none."""
    out = _row_lower_envelope(np.square(column_distances(np.asarray(obstacle, bool))))  # no name keeps g alive
    return np.sqrt(out, out=out)
