"""Run-length encoding and blobs (CMVision style), vectorized over pixels.

Runs: for each row and each class of interest, maximal horizontal stretches
of that class (found with numpy diffs, no loop over pixels). Blobs: runs of
one class that overlap a run of the same class in the next row are merged
(connected components over runs, 4-connected, vectorized); each blob gets its
bounding box, pixel count and centroid. Only the landmark colours are encoded, so a frame has
tens to a few hundred runs, not thousands.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Blob:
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


def runs(classes, wanted):
    """Runs of the `wanted` classes in a (H, W) class image:
    arrays (cls, row, start, end) with end exclusive, sorted by class, row, start.
    One pass over the image for all classes: a run starts where the class
    changes along a row (or at the row's start) and ends where it changes again."""
    h, w = classes.shape
    change = np.empty((h, w + 1), bool)
    change[:, 0] = change[:, w] = True
    np.not_equal(classes[:, 1:], classes[:, :-1], out=change[:, 1:w])
    rows, cols = np.nonzero(change)  # per row: 0, the change columns, w (row-major order)
    last = cols == w
    start_row, start = rows[~last], cols[~last]  # every boundary but a row's end starts a run ...
    end = cols[1:][~last[:-1]]  # ... which ends at the next boundary of its row
    cls = classes[start_row, start]
    wanted_mask = np.zeros(256, bool)  # a lookup, cheaper than np.isin on every call
    wanted_mask[np.asarray(wanted, np.intp)] = True
    keep = wanted_mask[cls]
    cls, start_row, start, end = cls[keep].astype(int), start_row[keep], start[keep], end[keep]
    order = np.lexsort((start, start_row, cls))
    return cls[order], start_row[order], start[order], end[order]


def blobs(classes, wanted, min_pixels=4):
    """Blobs of the `wanted` classes with at least `min_pixels` pixels, largest first.
    Runs of one class in consecutive rows that overlap are joined (4-connected):
    the overlapping pairs come from two searches over the sorted runs, and the
    components from label propagation with pointer jumping, all vectorized."""
    cls, row, start, end = runs(classes, wanted)
    n = cls.size
    if n == 0:
        return []
    h, w = classes.shape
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
    out = [Blob(int(kinds[k]), int(u0[k]), int(u1[k]), int(v0[k]), int(v1[k]), int(pixels[k]), float(cu[k]), float(cv[k]))
           for k in np.flatnonzero(pixels >= min_pixels)]
    out.sort(key=lambda bl: -bl.pixels)
    return out
