"""Run-length encoding and blobs (CMVision style), vectorized over pixels.

Runs: for each row and each class of interest, maximal horizontal stretches
of that class (found with numpy diffs, no loop over pixels). Blobs: runs of
one class that overlap a run of the same class in the next row are merged
(connected components over runs, 4-connected, vectorized); each blob gets its
bounding box, pixel count and centroid. Only the landmark colours are encoded, so a frame has
tens to a few hundred runs, not thousands.
"""

from typing import NamedTuple

import numpy as np


class Blob(NamedTuple):  # a tuple: a tenth of a frozen dataclass's cost to make, and a frame makes dozens
    cls: int  # colour class index
    u0: int  # bounding box: first column
    u1: int  # one past the last column
    v0: int  # first row
    v1: int  # one past the last row
    pixels: int
    cu: float  # centroid, px (pixel centres at +0.5)
    cv: float

    @property
    def width(self):
        return self.u1 - self.u0

    @property
    def height(self):
        return self.v1 - self.v0


SEQUENTIAL_RUNS = 64  # up to this many runs, blobs are merged run by run (numpy's per-call cost dominates there)


def runs(classes, wanted):
    """Runs of the `wanted` classes in a (H, W) class image:
    arrays (cls, row, start, end) with end exclusive, sorted by class, row, start.
    One pass over the image for all classes: a run starts where the class
    changes along the flattened image or a row starts, and ends at the next such place."""
    h, w = classes.shape
    flat = classes.reshape(-1)
    n = flat.size
    boundary = np.empty(n + 1, bool)  # boundary[i]: a run starts at flat index i (n: the end)
    np.not_equal(flat[1:], flat[:-1], out=boundary[1:n])
    boundary[:n + 1:w] = True  # every row's start, and the end
    edges = np.flatnonzero(boundary)
    cls = flat[edges[:-1]]
    wanted_mask = np.zeros(256, bool)  # a lookup, cheaper than np.isin on every call
    wanted_mask[np.asarray(wanted, np.intp)] = True
    keep = np.flatnonzero(wanted_mask[cls])
    keep = keep[np.argsort(cls[keep], kind="stable")]  # by class, then (already) row and start
    first, cls = edges[keep], cls[keep].astype(int)
    row = first // w
    return cls, row, first - row * w, edges[keep + 1] - row * w


def blobs(classes, wanted, min_pixels=4, sequential_runs=SEQUENTIAL_RUNS):
    """Blobs of the `wanted` classes with at least `min_pixels` pixels, largest first.
    Runs of one class in consecutive rows that overlap are joined (4-connected).
    With at most `sequential_runs` runs a union-find over the runs' Python lists
    merges them (a frame's landmarks are a few dozen runs); beyond, the overlapping
    pairs come from two searches over the sorted runs and the components from
    label propagation with pointer jumping, all vectorized. Both give the same blobs."""
    cls, row, start, end = runs(classes, wanted)
    if cls.size <= sequential_runs:
        found = _blobs_sequential(cls.tolist(), row.tolist(), start.tolist(), end.tolist())
    else:
        found = _blobs_vectorized(cls, row, start, end, classes.shape)
    out = [b for b in found if b.pixels >= min_pixels]
    out.sort(key=lambda bl: -bl.pixels)
    return out


def _blobs_sequential(cls, row, start, end):
    """Blobs of sorted runs (lists), in the order of their first run."""
    n = len(cls)
    parent = list(range(n))
    key = [c * 65536 + r for c, r in zip(cls, row)]  # (class, row), increasing along the runs
    j0 = 0  # the first run of the row below run i's (key[i] + 1): it only moves forward
    for i in range(n):
        below, s_i, e_i = key[i] + 1, start[i], end[i]
        if j0 <= i:
            j0 = i + 1
        while j0 < n and key[j0] < below:
            j0 += 1
        j = j0
        while j < n and key[j] == below and start[j] < e_i:
            if end[j] > s_i:  # they share a column: one blob
                ri, rj = i, j
                while parent[ri] != ri:
                    ri = parent[ri]
                while parent[rj] != rj:
                    rj = parent[rj]
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)  # roots stay each blob's first run
            j += 1
    stats = {}  # root -> [class, pixels, sum of u, sum of v, u0, u1, v0, v1]
    for i in range(n):
        r = i
        while parent[r] != r:
            r = parent[r]
        parent[i] = r
        length = float(end[i] - start[i])
        su, sv = 0.5 * (start[i] + end[i]) * length, (row[i] + 0.5) * length
        s = stats.get(r)
        if s is None:
            stats[r] = [cls[i], length, su, sv, start[i], end[i], row[i], row[i] + 1]
        else:
            s[1] += length
            s[2] += su
            s[3] += sv
            if start[i] < s[4]:
                s[4] = start[i]
            if end[i] > s[5]:
                s[5] = end[i]
            s[7] = row[i] + 1
    return [Blob(c, u0, u1, v0, v1, int(px), su / px, sv / px) for c, px, su, sv, u0, u1, v0, v1 in stats.values()]


def _blobs_vectorized(cls, row, start, end, shape):
    """Blobs of sorted runs (arrays), in the order of their first run."""
    n = cls.size
    if n == 0:
        return []
    h, w = shape
    key = cls * (h + 1) + row  # runs are sorted by (key, start); a row's ends are sorted too
    k_start, k_end = key * (w + 1) + start, key * (w + 1) + end
    nxt = (key + 1) * (w + 1)
    lo = np.searchsorted(k_end, nxt + start, side="right")  # first run of the next row ending after i starts
    hi = np.searchsorted(k_start, nxt + end, side="left")  # first run of the next row starting at or after i ends
    count = np.maximum(hi - lo, 0)
    a = np.repeat(np.arange(n), count)
    b = np.repeat(lo, count) + np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    label = np.arange(n)
    while a.size:
        m = np.minimum(label[a], label[b])
        new = label.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        new = new[new]  # pointer jumping: follow labels to their roots
        if np.array_equal(new, label):
            break
        label = new
    roots, blob_of = np.unique(label, return_inverse=True)
    length = (end - start).astype(float)
    pixels = np.bincount(blob_of, length)
    cu = np.bincount(blob_of, 0.5 * (start + end) * length) / pixels
    cv = np.bincount(blob_of, (row + 0.5) * length) / pixels
    order = np.argsort(blob_of, kind="stable")
    first = np.searchsorted(blob_of[order], np.arange(roots.size))
    u0 = np.minimum.reduceat(start[order], first)
    u1 = np.maximum.reduceat(end[order], first)
    v0 = np.minimum.reduceat(row[order], first)
    v1 = np.maximum.reduceat(row[order], first) + 1
    kinds = cls[order][first]
    return [Blob(int(kinds[k]), int(u0[k]), int(u1[k]), int(v0[k]), int(v1[k]), int(pixels[k]), float(cu[k]),
                 float(cv[k])) for k in range(roots.size)]



def region_blob(roi, cls, u0=0, v0=0, min_pixels=4):
    """All of a class image's `cls` pixels taken as one blob (a window drawn around one
    coarse blob): its box, pixel count and centroid in frame px, the window at (u0, v0);
    None under `min_pixels`."""
    rows, cols = np.nonzero(roi == cls)  # rows increase
    n = rows.size
    if n < min_pixels:
        return None
    return Blob(int(cls), int(cols.min()) + u0, int(cols.max()) + 1 + u0, int(rows[0]) + v0, int(rows[-1]) + 1 + v0, n,
                float(cols.sum()) / n + 0.5 + u0, float(rows.sum()) / n + 0.5 + v0)
