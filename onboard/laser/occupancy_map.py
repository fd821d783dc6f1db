"""Occupancy grids in ROS map_server form (`map.yaml` + a PGM or PNG image), with markers.

The YAML keys read are map_server's: `image` (path, relative to the YAML),
`resolution` (m per cell), `origin` ([x, y, yaw] of the lower-left cell, m
and rad; yaw must be 0 here), `negate` (0/1 or a boolean), `mode`
(trinary, scale or raw), `occupied_thresh` and `free_thresh` (probabilities).
With the image's shade s (0 black .. 1 white, channels averaged; map_files),
as map_server reads it:
- trinary (the default): occupancy p = 1 - s (s when negated); an obstacle
  when p > occupied_thresh, known free when p < free_thresh, unknown otherwise;
- scale: the same, and a pixel with alpha < 1 is unknown whatever its shade;
- raw: the pixel's value v = 255 s is the occupancy in percent (0 free, 100
  occupied, above 100 unknown; negate does not apply), p = v / 100 against the
  same thresholds.
Unknown cells are no obstacle to the likelihood field (as in AMCL) but no
place to put the robot either. Our addition: `markers: [[x, y], ...]`,
retro-reflective markers in the map frame (m), and `off_map: unknown|wall`, what
lies beyond the image (default unknown: nothing a beam can hit, as AMCL's model
scores an endpoint off its map; wall: the image's border is one), taken by the
simulated scanner and the sensor model alike. No YAML library is needed on
the robot (map_files reads the subset map YAMLs use).

The likelihood field (distance to the nearest obstacle, m) and the distance
to the nearest marker are precomputed (onboard.laser.distance_transform) and
cached next to the map as `<map>.fields.npz`, rebuilt when the map changes.
"""

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from onboard.laser.distance_transform import distance_transform
from onboard.laser.map_files import read_map_image, read_map_yaml
from onboard.errors import ConfigError
from onboard.safe_files import read_regular
from onboard.resources import resolve

MAP_MODES = ("trinary", "scale", "raw")
OFF_MAP = ("unknown", "wall")
FIELDS_VERSION = 2  # the cache's: 2 = float32 fields of the linear-time transform (older caches are rebuilt)


@dataclass
class OccupancyMap:
    resolution: float  # m per cell
    origin: tuple  # (x, y) of the lower-left corner of cell (0, 0), m
    obstacle: np.ndarray  # (H, W) bool, row 0 at the bottom (y up)
    markers: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (M, 2) m
    obstacle_distance: np.ndarray | None = None  # (H, W) float32, m
    marker_distance: np.ndarray | None = None  # (H, W) float32, m; inf without markers
    known_free: np.ndarray | None = None  # (H, W) bool: p < free_thresh (None: every non-obstacle cell)
    off_map: str = "unknown"  # what lies beyond the image: "unknown" (nothing to hit) or "wall"

    def off_map_pad(self, far):
        """The distance to an obstacle to assume off the map: 0 beside a wall, else `far` (m).
        The simulated scanner and the sensor model both take it, so they agree."""
        return 0.0 if self.off_map == "wall" else far

    def cells(self, x, y):
        """(row, col) integer indices of points, and whether they lie inside the map."""
        col = np.floor((np.asarray(x) - self.origin[0]) / self.resolution).astype(np.intp)
        row = np.floor((np.asarray(y) - self.origin[1]) / self.resolution).astype(np.intp)
        h, w = self.obstacle.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        return np.clip(row, 0, h - 1), np.clip(col, 0, w - 1), inside

    def padded_cells(self, x, y):
        """Points (m) in the padded grid's cell units (column, row; fractional)."""
        return ((np.asarray(x) - self.origin[0]) / self.resolution + 1.0,
                (np.asarray(y) - self.origin[1]) / self.resolution + 1.0)

    def padded_index_of_cells(self, col, row):
        """Flat indices into `padded_field` of points in padded cell units; points off
        the map land in the one-cell pad around it. `col` and `row` are clipped in place."""
        h, w = self.obstacle.shape
        col = np.clip(col, 0.0, w + 1.0, out=col).astype(np.intp)
        row = np.clip(row, 0.0, h + 1.0, out=row).astype(np.intp)
        row *= w + 2
        row += col
        return row

    def padded_index(self, x, y):
        """Flat indices into `padded_field` of points (m)."""
        col, row = self.padded_cells(x, y)
        return self.padded_index_of_cells(np.array(col, float), np.array(row, float))

    def padded_field(self, name, pad_value):
        """The obstacle or marker distance field, flattened, with a one-cell border of
        `pad_value` (cached per name and value)."""
        key = (name, pad_value)
        cache = self.__dict__.setdefault("_padded", {})
        if key not in cache:
            f = self.obstacle_distance if name == "obstacle" else self.marker_distance
            cache[key] = np.pad(f, 1, constant_values=pad_value).ravel()
        return cache[key]

    def standable(self, clearance):
        """(H, W) bool: known-free cells more than `clearance` m from any obstacle,
        where a robot of that radius can stand (not unknown space)."""
        free = ~self.obstacle if self.known_free is None else self.known_free
        return free & (self.obstacle_distance > clearance)

    def free_cells(self, clearance):
        """(row, col) of the `standable` cells. (K, 2)."""
        return np.argwhere(self.standable(clearance))

    def free_bounds(self, clearance):
        """(xmin, xmax, ymin, ymax), m: the extent of `free_cells(clearance)`."""
        free = self.free_cells(clearance)
        if len(free) == 0:
            raise ConfigError(f"the map has no cell more than {clearance} m from an obstacle")
        return self._extent(free)

    def obstacle_bounds(self):
        """(xmin, xmax, ymin, ymax), m: the extent of the obstacle cells; None without any."""
        cells = np.argwhere(self.obstacle)
        return self._extent(cells) if len(cells) else None

    def _extent(self, cells):
        """(xmin, xmax, ymin, ymax), m, of the (row, col) cells (K, 2), K > 0."""
        (r0, c0), (r1, c1) = cells.min(axis=0), cells.max(axis=0) + 1
        x0, y0, res = self.origin[0], self.origin[1], self.resolution
        return (x0 + c0 * res, x0 + c1 * res, y0 + r0 * res, y0 + r1 * res)

    def compute_fields(self):
        self.__dict__.pop("_padded", None)
        self.__dict__.pop("_log_fields", None)
        res = np.float32(self.resolution)
        if self.off_map == "wall":  # the border is a wall: distances reach it too (a frame of obstacle cells)
            framed = np.pad(self.obstacle, 1, constant_values=True)
            self.obstacle_distance = np.ascontiguousarray(distance_transform(framed)[1:-1, 1:-1])
        else:
            self.obstacle_distance = distance_transform(self.obstacle)
        self.obstacle_distance *= res
        if len(self.markers):
            grid = np.zeros(self.obstacle.shape, bool)
            r, c, inside = self.cells(self.markers[:, 0], self.markers[:, 1])
            grid[r[inside], c[inside]] = True
            self.marker_distance = distance_transform(grid)
            self.marker_distance *= res
        else:
            self.marker_distance = np.broadcast_to(np.float32(np.inf), self.obstacle.shape)  # no markers: no memory


def _number(meta, key, default, where):
    v = meta.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ConfigError(f"{where}: '{key}' must be a number, got {v!r}")
    return float(v)


def occupancy(shade, alpha, mode, negate, occupied_thresh, free_thresh):
    """(obstacle, known free) (H, W) bool of an image's shade and alpha under a map_server mode (module doc).
    The shade array is overwritten."""
    p = shade  # worked in place: the image's shade is not needed after this
    if mode == "raw":
        np.rint(np.multiply(p, 255.0, out=p), out=p)
        p /= 100.0
        unknown = p > 1.0
    else:
        if not negate:
            np.subtract(1.0, p, out=p)
        unknown = alpha < 1.0 if mode == "scale" and alpha is not None else np.zeros(shade.shape, bool)
    return (p > occupied_thresh) & ~unknown, (p < free_thresh) & ~unknown


def map_digest(yaml_path):
    """SHA-256 (hex) of a map: its YAML and its image, so a log can say which map it ran on."""
    yaml_path = resolve("maps", yaml_path)
    meta = read_map_yaml(yaml_path)
    import hashlib  # here, not at the top: it loads OpenSSL (3.6 MB resident), which a landmark robot never needs

    h = hashlib.sha256()
    for path in (Path(yaml_path), Path(yaml_path).parent / str(meta.get("image", ""))):
        try:
            h.update(read_regular(path))
        except OSError as e:
            raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    return h.hexdigest()


def load_map(yaml_path, cache=True):
    """An OccupancyMap with its distance fields (from the cache when it is current)."""
    yaml_path = resolve("maps", yaml_path)
    meta = read_map_yaml(yaml_path)
    where = str(yaml_path)
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise ConfigError(f"{where}: missing key '{key}'")
    res = meta["resolution"]
    if not isinstance(res, (int, float)) or not res > 0:
        raise ConfigError(f"{where}: 'resolution' must be a positive number (m per cell)")
    origin = meta["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3 or not all(isinstance(v, (int, float)) for v in origin):
        raise ConfigError(f"{where}: 'origin' must be [x, y, yaw]")
    if origin[2] != 0:
        raise ConfigError(f"{where}: a rotated origin (yaw {origin[2]}) is not supported; rotate the image instead")
    occ, free_thresh = (_number(meta, k, d, where) for k, d in (("occupied_thresh", 0.65), ("free_thresh", 0.196)))
    if not 0 < occ < 1:
        raise ConfigError(f"{where}: 'occupied_thresh' must be in (0, 1)")
    if not 0 <= free_thresh <= occ:
        raise ConfigError(f"{where}: 'free_thresh' must be in [0, occupied_thresh]")
    negate = meta.get("negate", 0)
    if negate not in (0, 1):  # True and False are 1 and 0
        raise ConfigError(f"{where}: 'negate' must be 0, 1, true or false, got {negate!r}")
    mode = meta.get("mode", "trinary")
    if mode not in MAP_MODES:
        raise ConfigError(f"{where}: 'mode' must be one of {', '.join(MAP_MODES)}, got {mode!r}")
    off_map = meta.get("off_map", "unknown")
    if off_map not in OFF_MAP:
        raise ConfigError(f"{where}: 'off_map' must be one of {', '.join(OFF_MAP)}, got {off_map!r}")
    image_path = Path(yaml_path).parent / str(meta["image"])
    obstacle, known_free = occupancy(*read_map_image(image_path), mode, bool(negate), occ, free_thresh)
    try:
        markers = np.array(meta.get("markers", []), float).reshape(-1, 2)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: 'markers' must be a list of [x, y] pairs (m)") from None
    if not np.isfinite(markers).all():
        raise ConfigError(f"{where}: 'markers' must be finite")
    m = OccupancyMap(float(res), (float(origin[0]), float(origin[1])), obstacle[::-1].copy(), markers,
                     known_free=known_free[::-1].copy(), off_map=off_map)
    cache_path = Path(str(yaml_path) + ".fields.npz")
    stamp = np.array([os.path.getmtime(yaml_path), os.path.getmtime(image_path), FIELDS_VERSION])
    if cache and cache_path.exists():
        try:
            with np.load(cache_path) as z:
                if np.array_equal(z["stamp"], stamp) and z["obstacle_distance"].shape == m.obstacle.shape:
                    m.obstacle_distance, m.marker_distance = z["obstacle_distance"], z["marker_distance"]
                    return m
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache is rebuilt
    m.compute_fields()
    if cache:
        try:
            np.savez_compressed(cache_path, stamp=stamp, obstacle_distance=m.obstacle_distance,
                                marker_distance=m.marker_distance)
        except OSError:
            pass  # a read-only map directory: no cache, recomputed next time
    return m
