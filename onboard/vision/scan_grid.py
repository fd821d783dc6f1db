"""The scan grid: which pixels vision looks at first, set from the camera's pose.

A legged robot's CPU cannot classify every pixel (rUNSWift's and UT Austin
Villa's subsampled scan lines, B-Human's scan grid). Where a landmark can
appear in the image, and how small it can be there, follows from geometry:

- a landmark whose coloured part spans heights lo..hi relative to the camera
  (m, up), at horizontal distance d, covers elevations atan(lo / d)..atan(hi / d);
- so an image row, whose pixels look at elevations e_lo..e_hi (over the row's
  columns, widened by `margin` for the body's pitch and roll while walking),
  can hold that landmark only for d in a range [d_near, d_far], clipped to the
  distances it can be seen from (`near`..`far`, m);
- at d_far it is smallest: f W / d_far px wide and f h / d_far px tall, W its
  width, h its smallest colour band (a beacon's band, a goal's height).

Columns are sampled every `col_step` px, the smallest width any row can show
divided by `hits` (samples across it); rows are sampled at each row's own step,
its smallest band height divided by `hits`, so the grid is dense at the
horizon (far landmarks: small) and sparse away from it (near ones: big). Rows
no landmark can reach are not sampled at all. A landmark narrower than
`col_step` or a band shorter than its row step can fall between the lines:
docs/performance.md says at which distance that starts.

The grid depends on the head's tilt only (pan turns about the vertical, which
moves no row), so it is computed once per tilt, rounded to `TILT_QUANTUM`
(far inside `margin`), and kept.
"""

import math
from dataclasses import dataclass

import numpy as np

from onboard.vision.camera import CameraModel, camera_position, pixel_rays

TILT_QUANTUM = 0.01  # rad: the grid is kept per tilt rounded to this
CACHED_GRIDS = 256  # grids kept (one per tilt quantum seen): ~10 kB each


@dataclass(frozen=True)
class Shape:
    """What the grid must catch of one landmark: its coloured part from `lo` to `hi`
    m above the ground, `width` m wide, its smallest colour band `band` m tall."""

    lo: float
    hi: float
    width: float
    band: float


@dataclass(frozen=True)
class ScanGrid:
    """Sampled pixels: `rows` (px, increasing) x columns `col_start + k col_step`.
    `row_above[k]` / `row_below[k]`: the rows just past sampled row k's neighbours
    (the first row and one past the last a blob seen at row k only can reach)."""

    rows: np.ndarray
    col_start: int
    col_step: int
    cols: np.ndarray
    row_above: np.ndarray
    row_below: np.ndarray
    row_tan: np.ndarray = None  # (height + 1,) tan of the elevation of each row edge (px v = 0..height), centre column
    camera_height: float = 0.0  # m above the ground

    @property
    def samples(self):
        return self.rows.size * self.cols.size


def shapes_of(field):
    """The `Shape` of every landmark vision can see in `field` (beacons' bands, goals)."""
    out = []
    for lm in field.landmarks:
        if lm.colors and lm.width > 0 and lm.height > 0:
            out.append(Shape(lm.base, lm.base + lm.height, lm.width, lm.height / len(lm.colors)))
    return out


def farthest_sighting(field):
    """m: the largest horizontal distance from any point of the carpet to any landmark."""
    x0, x1, y0, y1 = field.carpet
    corners = np.array([[x0, y0], [x0, y1], [x1, y0], [x1, y1]])
    if field.xy.size == 0:
        return 0.0
    return float(np.max(np.hypot(field.xy[:, None, 0] - corners[None, :, 0], field.xy[:, None, 1] - corners[None, :, 1])))


def _distance_range(lo, hi, t_lo, t_hi, near, far):
    """Per row, the horizontal distances (d_near, d_far) at which a part from lo to hi m
    (relative to the camera) covers some elevation with tangent in t_lo..t_hi; d_far < d_near:
    none. Arrays over rows."""
    d_near = np.full(t_lo.shape, near)
    d_far = np.full(t_lo.shape, far)
    with np.errstate(divide="ignore", invalid="ignore"):
        # its bottom at or under the row's top: lo <= d t_hi
        up = t_hi >= 0
        d_near = np.where(up & (lo > 0), np.maximum(d_near, lo / t_hi), d_near)
        d_far = np.where(~up, np.where(lo < 0, np.minimum(d_far, lo / t_hi), -1.0), d_far)
        # its top at or over the row's bottom: hi >= d t_lo
        down = t_lo < 0
        d_near = np.where(down & (hi < 0), np.maximum(d_near, hi / t_lo), d_near)
        d_far = np.where(~down, np.where(hi > 0, np.minimum(d_far, hi / t_lo), -1.0), d_far)
    return d_near, d_far


def make_grid(cam: CameraModel, shapes, tilt, near, far, margin, hits=1.0, max_step=16):
    """The scan grid for a head tilted `tilt` rad (nose down positive); see the module doc.
    `near`..`far` m: the distances a landmark is seen from."""
    h, w = cam.height, cam.width
    zc = float(camera_position(cam, 0.0, tilt)[2])
    v = np.arange(h) + 0.5
    # elevations along the row at its middle and at its ends (|elevation| is smallest at the ends)
    us = np.concatenate([np.full(h, 0.5 * w), np.full(h, 0.5)])
    r = pixel_rays(cam, us, np.concatenate([v, v]), 0.0, tilt)
    e = np.arctan2(r[2], np.hypot(r[0], r[1])).reshape(2, h)
    t_lo, t_hi = np.tan(e.min(axis=0) - margin), np.tan(e.max(axis=0) + margin)
    f_px = cam.focal * math.cos(cam.hfov / 2) ** 2  # px per rad at the image's side, where things look smallest
    width_px = np.full(h, np.inf)
    band_px = np.full(h, np.inf)
    for s in shapes:
        d_near, d_far = _distance_range(s.lo - zc, s.hi - zc, t_lo, t_hi, near, far)
        ok = d_far >= d_near
        with np.errstate(divide="ignore"):
            width_px = np.where(ok, np.minimum(width_px, f_px * s.width / d_far), width_px)
            band_px = np.where(ok, np.minimum(band_px, cam.focal * s.band / d_far), band_px)
    edges = pixel_rays(cam, np.full(h + 1, 0.5 * w), np.arange(h + 1.0), 0.0, tilt)
    row_tan = edges[2] / np.hypot(edges[0], edges[1])
    reachable = np.isfinite(width_px)
    reachable[-1] = False  # the last row is not sampled (its words are read past the frame: refinement reads it)
    if not reachable.any():
        empty = np.zeros(0, np.intp)
        return ScanGrid(empty, 0, w, empty, empty, empty, row_tan, zc)
    col_step = int(np.clip(np.floor(width_px[reachable].min() / hits), 1, max_step))
    row_step = np.clip(np.floor(band_px / hits), 1, max_step).astype(int)
    rows, k = [], int(np.flatnonzero(reachable)[0])
    while k < h:
        if not reachable[k]:
            k += 1
            continue
        rows.append(k)
        step = 1
        while step < row_step[k] and k + step < h and step < row_step[k + step]:
            step += 1  # the next sample no farther than any row in between allows
        k += step
    rows = np.array(rows, np.intp)
    col_start = (w - 1 - (w - 1) // col_step * col_step) // 2  # the sampled columns centred in the image
    cols = np.arange(col_start, w, col_step, dtype=np.intp)
    above = np.concatenate([[0], rows[:-1] + 1])
    below = np.concatenate([rows[1:], [h]])
    return ScanGrid(rows, col_start, col_step, cols, above, below, row_tan, zc)


class GridCache:
    """Scan grids by tilt (rounded to TILT_QUANTUM), made on first use: `grid(tilt)`."""

    def __init__(self, cam, field, near, far, margin, hits, max_step):
        self._args = (cam, shapes_of(field), near, far, margin, hits, max_step)
        self._grids = {}

    def grid(self, tilt) -> ScanGrid:
        key = round(float(tilt) / TILT_QUANTUM) if math.isfinite(tilt) else 0
        g = self._grids.get(key)
        if g is None:
            if len(self._grids) >= CACHED_GRIDS:
                self._grids.pop(next(iter(self._grids)))  # the oldest: a head sweeps few tilts
            cam, shapes, near, far, margin, hits, max_step = self._args
            g = self._grids[key] = make_grid(cam, shapes, key * TILT_QUANTUM, near, far, margin, hits, max_step)
        return g
