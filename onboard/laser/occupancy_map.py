"""Occupancy grids in ROS map_server form (`map.yaml` + PGM), with markers.

The YAML keys read are map_server's: `image` (path, relative to the YAML),
`resolution` (m per cell), `origin` ([x, y, yaw] of the lower-left cell, m
and rad; yaw must be 0 here), `negate` (0 or 1), `occupied_thresh` and
`free_thresh` (probabilities). Cell occupancy p = (255 - value) / 255 (or
value / 255 when negated); a cell is an obstacle when p > occupied_thresh, known
free when p < free_thresh, unknown otherwise: unknown cells are no obstacle to
the likelihood field (as in AMCL) but no place to put the robot either.
Our addition: `markers: [[x, y], ...]`, retro-reflective markers in the map
frame (m). The YAML is the flat subset map_server writes (key: value, lists
in brackets); no YAML library is needed on the robot.

The likelihood field (distance to the nearest obstacle, m) and the distance
to the nearest marker are precomputed (onboard.laser.distance_transform) and
cached next to the map as `<map>.fields.npz`, rebuilt when the map changes.
"""

import ast
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from onboard.laser.distance_transform import distance_transform
from onboard.errors import ConfigError
from onboard.safe_files import read_regular
from onboard.resources import resolve


@dataclass
class OccupancyMap:
    resolution: float  # m per cell
    origin: tuple  # (x, y) of the lower-left corner of cell (0, 0), m
    obstacle: np.ndarray  # (H, W) bool, row 0 at the bottom (y up)
    markers: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (M, 2) m
    obstacle_distance: np.ndarray | None = None  # (H, W) m
    marker_distance: np.ndarray | None = None  # (H, W) m; inf without markers
    known_free: np.ndarray | None = None  # (H, W) bool: p < free_thresh (None: every non-obstacle cell)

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
        (r0, c0), (r1, c1) = free.min(axis=0), free.max(axis=0) + 1
        x0, y0, res = self.origin[0], self.origin[1], self.resolution
        return (x0 + c0 * res, x0 + c1 * res, y0 + r0 * res, y0 + r1 * res)

    def compute_fields(self):
        self.__dict__.pop("_padded", None)
        self.__dict__.pop("_log_fields", None)
        self.obstacle_distance = distance_transform(self.obstacle) * self.resolution
        if len(self.markers):
            grid = np.zeros(self.obstacle.shape, bool)
            r, c, inside = self.cells(self.markers[:, 0], self.markers[:, 1])
            grid[r[inside], c[inside]] = True
            self.marker_distance = distance_transform(grid) * self.resolution
        else:
            self.marker_distance = np.full(self.obstacle.shape, np.inf)


MAX_YAML_BYTES = 64 * 1024  # a map YAML is a dozen lines


def read_pgm(path):
    """A PGM image (P5 binary or P2 text, maxval <= 255) as (H, W) uint8, row 0 at the top."""
    try:
        data = read_regular(path)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except ValueError:  # e.g. a NUL in the image name
        raise ConfigError(f"{path!r}: not a usable file name") from None
    tokens, pos = [], 0
    while len(tokens) < 4:  # magic, width, height, maxval; '#' comments allowed
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.find(b"\n", pos) + 1 or len(data)
            continue
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        if end == pos:
            raise ConfigError(f"{path}: truncated PGM header")
        tokens.append(data[pos:end])
        pos = end
    magic = tokens[0]
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise ConfigError(f"{path}: bad PGM header {tokens!r}") from None
    if magic not in (b"P5", b"P2") or not 0 < maxval <= 255 or w <= 0 or h <= 0:
        raise ConfigError(f"{path}: not an 8-bit PGM (P5 or P2), got {magic!r} maxval {maxval}")
    if magic == b"P5":
        pixels = np.frombuffer(data, np.uint8, count=w * h, offset=pos + 1) if len(data) >= pos + 1 + w * h else None
    else:
        values = data[pos:].split()
        pixels = np.array([int(v) for v in values[:w * h]], np.uint8) if len(values) >= w * h else None
    if pixels is None:
        raise ConfigError(f"{path}: PGM data shorter than {w}x{h}")
    img = pixels.reshape(h, w).astype(np.float64)
    return np.rint(img * 255.0 / maxval).astype(np.uint8)


def read_map_yaml(path):
    """The flat key: value YAML map_server writes, as a dict (values parsed as Python literals)."""
    try:
        text = read_regular(path, MAX_YAML_BYTES, text=True)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (map YAML)") from None
    out = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise ConfigError(f"{path}: line {n}: expected 'key: value'")
        value = value.strip()
        try:
            out[key.strip()] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key.strip()] = value.strip("'\"")  # a bare string (the image name)
    return out


def _number(meta, key, default, where):
    v = meta.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ConfigError(f"{where}: '{key}' must be a number, got {v!r}")
    return float(v)


def map_digest(yaml_path):
    """SHA-256 (hex) of a map: its YAML and its image, so a log can say which map it ran on."""
    yaml_path = resolve("maps", yaml_path)
    meta = read_map_yaml(yaml_path)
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
    image_path = Path(yaml_path).parent / str(meta["image"])
    img = read_pgm(image_path)
    negate = meta.get("negate", 0)
    if negate not in (0, 1):
        raise ConfigError(f"{where}: 'negate' must be 0 or 1")
    p = img / 255.0 if negate else (255.0 - img) / 255.0
    try:
        markers = np.array(meta.get("markers", []), float).reshape(-1, 2)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: 'markers' must be a list of [x, y] pairs (m)") from None
    if not np.isfinite(markers).all():
        raise ConfigError(f"{where}: 'markers' must be finite")
    m = OccupancyMap(float(res), (float(origin[0]), float(origin[1])), (p > occ)[::-1].copy(), markers,
                     known_free=(p < free_thresh)[::-1].copy())
    cache_path = Path(str(yaml_path) + ".fields.npz")
    stamp = np.array([os.path.getmtime(yaml_path), os.path.getmtime(image_path)])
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
