"""An occupancy grid from scans with known poses, by ray casting (off-board).

For every beam that returned: the cell of its endpoint gets a hit, every cell
the beam crossed before it a miss (each cell once per beam). A cell's
occupancy is hits / (hits + misses); written as map_server's map_saver writes a
trinary map: occupied (p > occupied_thresh) black 0, free (p < free_thresh)
254, unknown (never crossed, or in between) 205, with the same thresholds in
the YAML, so map_server and our loader read back the same cells.
"""

import math

import numpy as np

from onboard.errors import LeggedMclError

OCCUPIED, FREE, UNKNOWN = 0, 254, 205  # map_saver's grey levels


def scan_points(pose, scan, laser_pose, max_range):
    """(origin (2,), endpoints (K, 2)) of a scan's returning beams in the map frame (m)."""
    x, y, th = pose
    lx, ly, lth = laser_pose
    c, s = math.cos(th), math.sin(th)
    ox, oy = x + c * lx - s * ly, y + s * lx + c * ly
    r = np.asarray(scan["ranges"], float)
    a = scan["angle_min"] + scan["angle_increment"] * np.arange(r.size) + th + lth
    ok = np.isfinite(r) & (r > 0) & (r < max_range)
    return np.array([ox, oy]), np.c_[ox + r[ok] * np.cos(a[ok]), oy + r[ok] * np.sin(a[ok])]


def build_grid(views, resolution, margin=1.0):
    """Hit and miss counts (H, W) int32 and the origin (x, y) of cell (0, 0) (row 0 at the
    bottom) from `views`: a list of (origin (2,), endpoints (K, 2)) in the map frame."""
    if not views:
        raise LeggedMclError("no scan with a pose to build a map from")
    pts = np.vstack([np.vstack([o[None], e]) for o, e in views])
    lo = np.floor((pts.min(axis=0) - margin) / resolution) * resolution
    hi = pts.max(axis=0) + margin
    w, h = (np.ceil((hi - lo) / resolution).astype(int) + 1)
    if w * h > 12000 * 12000:
        raise LeggedMclError(f"the scans span {w}x{h} cells at {resolution} m: use a coarser --resolution")
    hits, misses = np.zeros(h * w, np.int32), np.zeros(h * w, np.int32)
    step = 0.5 * resolution
    for origin, ends in views:
        if len(ends) == 0:
            continue
        d = ends - origin
        length = np.hypot(d[:, 0], d[:, 1])
        n = np.maximum((length / step).astype(int), 1)
        beam = np.repeat(np.arange(len(ends)), n)
        frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)  # 0 .. < 1 along each beam
        px = origin[0] + d[beam, 0] * frac
        py = origin[1] + d[beam, 1] * frac
        cell = _cell(px, py, lo, resolution, w)
        end_cell = _cell(ends[:, 0], ends[:, 1], lo, resolution, w)
        crossed = cell != end_cell[beam]  # the endpoint's own cell is a hit, not a miss
        pairs = np.unique(beam[crossed].astype(np.int64) * (h * w) + cell[crossed])  # each cell once per beam
        np.add.at(misses, pairs % (h * w), 1)
        np.add.at(hits, end_cell, 1)
    return hits.reshape(h, w), misses.reshape(h, w), (float(lo[0]), float(lo[1]))


def _cell(x, y, lo, res, w):
    return np.floor((y - lo[1]) / res).astype(np.int64) * w + np.floor((x - lo[0]) / res).astype(np.int64)


def trinary_image(hits, misses, occupied_thresh=0.65, free_thresh=0.196):
    """The map_saver image (H, W) uint8, row 0 at the top, of hit/miss counts."""
    seen = hits + misses
    p = np.divide(hits, seen, out=np.zeros(hits.shape), where=seen > 0)
    img = np.full(hits.shape, UNKNOWN, np.uint8)
    img[(seen > 0) & (p < free_thresh)] = FREE
    img[(seen > 0) & (p > occupied_thresh)] = OCCUPIED
    return img[::-1]


def write_map(yaml_file, pgm_file, image_name, image, resolution, origin, occupied_thresh=0.65, free_thresh=0.196):
    """Write a map in map_server form: the image as a P5 PGM to `pgm_file`, the YAML naming
    it `image_name` (relative to the YAML) to `yaml_file`."""
    h, w = image.shape
    with open(pgm_file, "wb") as f:
        f.write(f"P5\n# legged-mcl map from-log\n{w} {h}\n255\n".encode() + image.tobytes())
    with open(yaml_file, "w") as f:
        f.write(f"image: {image_name}\nmode: trinary\nresolution: {resolution}\n"
                f"origin: [{origin[0]:.6f}, {origin[1]:.6f}, 0.0]\nnegate: 0\n"
                f"occupied_thresh: {occupied_thresh}\nfree_thresh: {free_thresh}\n")
