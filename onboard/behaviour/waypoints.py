"""Where the behaviour's tasks walk: the figure-8 over a field, the paper's
go-to-point sequence (shipped as onboard/data/fields/paper-points.toml) and the
patrol's two ends of an area."""

import math

import numpy as np

from onboard.errors import ConfigError
from onboard.resources import shipped_path
from onboard.tomlconf import check_number, read_toml

POINTS_FILE = shipped_path("fields", "paper-points.toml")


def figure8_waypoints(field, n=40):
    """A figure-8 (lemniscate of Gerono) over most of the field, lobes along x."""
    a = 0.36 * field.length
    b = 0.36 * field.width
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [(a * math.sin(v), b * math.sin(2 * v)) for v in s]


def load_points(path=POINTS_FILE):
    """The go-to-point sequence: [[points]] tables with x, y (m) and theta (rad)."""
    data = read_toml(path)
    points = data.get("points")
    if not isinstance(points, list) or not points:
        raise ConfigError(f"{path}: expected [[points]] tables with x, y, theta")
    out = []
    for i, p in enumerate(points):
        if not isinstance(p, dict):
            raise ConfigError(f"{path}: points[{i}]: expected a table")
        try:
            out.append(tuple(check_number(p[k], f"{path}: points[{i}].{k}") for k in ("x", "y", "theta")))
        except KeyError as e:
            raise ConfigError(f"{path}: points[{i}]: missing key {e}") from None
    return out


def patrol_waypoints(bounds, margin=1.0):
    """Back and forth along the long axis of `bounds` (xmin, xmax, ymin, ymax), m,
    turning `margin` m from its ends (less in a short area)."""
    xmin, xmax, ymin, ymax = bounds
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    if xmax - xmin >= ymax - ymin:
        m = min(margin, 0.25 * (xmax - xmin))
        return [(xmin + m, cy), (xmax - m, cy)]
    m = min(margin, 0.25 * (ymax - ymin))
    return [(cx, ymin + m), (cx, ymax - m)]
