"""Reseeding (sensor resetting): poses triangulated from the landmarks seen.

Three ways to a pose, each vectorized over candidates (arrays of equal length):
- one landmark with distance and bearing: a circle of candidates around it;
- two landmarks with distances: the intersection of two circles, the side
  chosen by the order of the bearings;
- three landmarks' bearings: the ToTal three-object triangulation
  (Pierlot & Van Droogenbroeck, 2014).
Measurement noise is sampled into every candidate, so a reseeded cloud has
the spread the measurements allow.
"""

from itertools import combinations

import numpy as np

from onboard.angles import wrap_angle


def poses_from_range_bearing(lx, ly, d, b, phi):
    """Robot at distance d from landmark (lx, ly), in direction phi from it (rad,
    field frame), seeing it at body bearing b. Returns x, y, theta."""
    x = lx + d * np.cos(phi)
    y = ly + d * np.sin(phi)
    return x, y, wrap_angle(phi + np.pi - b)


def poses_from_two_ranges(l1, l2, d1, b1, d2, b2):
    """Robot at d1 from landmark l1 = (x, y) and d2 from l2, seeing them at bearings
    b1, b2. Of the two circle intersections, the one where l2 lies on the side
    of l1 that the bearings say. Inconsistent distances (circles apart) give the
    closest point on the line between them. Returns x, y, theta."""
    ex, ey = l2[0] - l1[0], l2[1] - l1[1]
    base = np.hypot(ex, ey)
    ex, ey = ex / base, ey / base
    a = (d1 * d1 - d2 * d2 + base * base) / (2.0 * base)
    h = np.sqrt(np.maximum(d1 * d1 - a * a, 0.0))
    # Seen from the robot, l2 is counter-clockwise of l1 (sin(b2 - b1) > 0) exactly
    # when the robot stands to the left of the directed line l1 -> l2.
    side = np.where(np.sin(b2 - b1) > 0, 1.0, -1.0)
    x = l1[0] + a * ex - side * h * ey
    y = l1[1] + a * ey + side * h * ex
    t1 = np.arctan2(l1[1] - y, l1[0] - x) - b1
    t2 = np.arctan2(l2[1] - y, l2[0] - x) - b2
    return x, y, wrap_angle(t1 + 0.5 * wrap_angle(t2 - t1))


def poses_from_three_bearings(l1, l2, l3, b1, b2, b3):
    """ToTal algorithm: the robot position from the bearings b1..b3 (rad, any common
    zero) of three landmarks; theta from the first. NaN where the geometry is
    degenerate (robot on the circle through the landmarks, or equal bearings)."""
    x1, y1 = l1[0] - l2[0], l1[1] - l2[1]
    x3, y3 = l3[0] - l2[0], l3[1] - l2[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t12 = 1.0 / np.tan(b2 - b1)
        t23 = 1.0 / np.tan(b3 - b2)
        t31 = (1.0 - t12 * t23) / (t12 + t23)
        x12, y12 = x1 + t12 * y1, y1 - t12 * x1
        x23, y23 = x3 - t23 * y3, y3 + t23 * x3
        x31, y31 = (x3 + x1) + t31 * (y3 - y1), (y3 + y1) - t31 * (x3 - x1)
        k31 = x1 * x3 + y1 * y3 + t31 * (x1 * y3 - x3 * y1)
        den = (x12 - x23) * (y23 - y31) - (y12 - y23) * (x23 - x31)
        x = l2[0] + k31 * (y12 - y23) / den
        y = l2[1] + k31 * (x23 - x12) / den
    theta = wrap_angle(np.arctan2(l1[1] - y, l1[0] - x) - b1)
    return x, y, theta


def triangulate(landmark_xy, bearing, distance, n, rng, cfg):
    """Up to n candidate poses (3, m) from observations of unique landmarks:
    `landmark_xy` (K, 2), `bearing` (K,) rad, `distance` (K,) m or NaN.

    Uses the most constraining methods the observations allow: two ranges
    (two or more distances) and three bearings (three or more landmarks), half
    each when both apply; otherwise a circle around a single ranged landmark
    (when cfg.single_landmark).
    Noise: bearing cfg.bearing_sigma rad, distance cfg.distance_sigma relative.
    """
    k = len(bearing)
    ranged = np.flatnonzero(np.isfinite(distance))
    methods = []
    if len(ranged) >= 2:
        methods.append("ranges")
    if k >= 3:
        methods.append("bearings")
    if not methods and len(ranged) == 1 and cfg.single_landmark:
        methods.append("circle")
    if not methods or n <= 0:
        return np.zeros((3, 0))
    counts = np.full(len(methods), n // len(methods))
    counts[: n % len(methods)] += 1
    out = []
    for method, m in zip(methods, counts):
        if method == "circle":
            i = ranged[0]
            d = distance[i] * (1.0 + cfg.distance_sigma * rng.standard_normal(m))
            b = bearing[i] + cfg.bearing_sigma * rng.standard_normal(m)
            phi = rng.uniform(-np.pi, np.pi, m)
            out.append(poses_from_range_bearing(landmark_xy[i, 0], landmark_xy[i, 1], d, b, phi))
            continue
        width = 2 if method == "ranges" else 3
        pool = ranged if method == "ranges" else np.arange(k)
        groups = np.array(list(combinations(pool, width)))
        pick = groups[rng.integers(len(groups), size=m)].T  # (width, m)
        b = bearing[pick] + cfg.bearing_sigma * rng.standard_normal(pick.shape)
        xy = landmark_xy[pick].transpose(2, 0, 1)  # (2, width, m)
        if method == "ranges":
            d = distance[pick] * (1.0 + cfg.distance_sigma * rng.standard_normal(pick.shape))
            out.append(poses_from_two_ranges(xy[:, 0], xy[:, 1], d[0], b[0], d[1], b[1]))
        else:
            out.append(poses_from_three_bearings(xy[:, 0], xy[:, 1], xy[:, 2], b[0], b[1], b[2]))
    poses = np.concatenate([np.stack(o) for o in out], axis=1)
    return poses[:, np.isfinite(poses).all(axis=0)]
