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

import math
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
    xy = np.stack(np.broadcast_arrays(*(np.asarray(v, float) for v in (l1[0], l2[0], l1[1], l2[1])))).reshape(2, 2, -1)
    pose = _two_ranges(xy, np.stack(np.broadcast_arrays(d1, d2)).reshape(2, -1),
                       np.stack(np.broadcast_arrays(b1, b2)).reshape(2, -1))
    return tuple(pose.reshape((3,) + np.shape(d1 + b1 + d2 + b2 + l1[0])))


def _two_ranges(xy, d, b):
    """`poses_from_two_ranges` stacked: landmarks xy (2 coordinates, 2 landmarks, m or 1)
    m, distances d and bearings b (2 landmarks, m). Returns poses (3, m)."""
    e = xy[:, 1] - xy[:, 0]  # l1 -> l2
    base = np.hypot(e[0], e[1])
    e /= base
    dsq = d * d
    a = (dsq[0] - dsq[1] + base * base) / (2.0 * base)  # along l1 -> l2
    # across it: seen from the robot, l2 is counter-clockwise of l1 (sin(b2 - b1) > 0)
    # exactly when the robot stands to the left of the directed line l1 -> l2
    h = np.copysign(np.sqrt(np.maximum(dsq[0] - a * a, 0.0)), np.sin(b[1] - b[0]))
    pose = np.empty((3,) + np.broadcast_shapes(xy.shape[2:], d.shape[1:], b.shape[1:]))
    np.multiply(a, e, out=pose[:2])
    pose[:2] += xy[:, 0]
    pose[0] -= h * e[1]
    pose[1] += h * e[0]
    t = np.arctan2(xy[1] - pose[1], xy[0] - pose[0])  # (2, m): field-frame direction to each landmark
    t -= b  # the heading each says
    np.arctan2(np.sin(t).sum(axis=0), np.cos(t).sum(axis=0), out=pose[2])  # their circular mean
    return pose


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


def triangulate(landmark_xy, bearing, distance, n, rng, cfg, around=None):
    """Up to n candidate poses (3, m) from observations of unique landmarks:
    `landmark_xy` (K, 2), `bearing` (K,) rad, `distance` (K,) m or NaN.

    Uses the most constraining methods the observations allow: two ranges
    (two or more distances) and three bearings (three or more landmarks), half
    each when both apply, from groups of landmarks seen at least
    cfg.min_separation apart (`_apart`); otherwise a circle around a ranged landmark
    (when cfg.single_landmark): at the directions from the landmark of positions
    drawn from `around` (2, M) m (the particle set's: where the set says the robot
    may be), or all around it when None.
    Noise: bearing cfg.bearing_sigma rad, distance cfg.distance_sigma relative.
    """
    k = len(bearing)
    ranged = [i for i, v in enumerate(distance.tolist()) if math.isfinite(v)]
    apart = _apart(bearing.tolist(), math.sin(cfg.min_separation))
    groups = {"ranges": [g for g in combinations(ranged, 2) if apart(g)],
              "bearings": [g for g in combinations(range(k), 3) if apart(g)]}
    methods = [m for m in ("ranges", "bearings") if groups[m]]
    if not methods and ranged and cfg.single_landmark:
        methods.append("circle")
    if not methods or n <= 0:
        return np.zeros((3, 0))
    each, extra = divmod(n, len(methods))
    out = [_triangulated(method, each + (j < extra), landmark_xy, bearing, distance, ranged, rng, cfg, around,
                         groups.get(method)) for j, method in enumerate(methods) if each + (j < extra) > 0]
    return out[0] if len(out) == 1 else np.concatenate(out, axis=1)


def _apart(bearing, least):
    """Whether a group of observations (indices) is seen at bearings at least asin(least) apart, pairwise:
    two circles cross at the angle between their landmarks' bearings, and a triangulation from
    landmarks seen nearly in line carries the measurement noise over divided by that sine."""
    return lambda group: all(abs(math.sin(bearing[i] - bearing[j])) >= least for i, j in combinations(group, 2))


def _triangulated(method, n, landmark_xy, bearing, distance, ranged, rng, cfg, around=None, groups=None):
    """n candidate poses (3, <= n) by one of `triangulate`'s methods, from its `groups` of observations."""
    if method == "circle":
        i = ranged[0]
        e = rng.standard_normal((2, n))
        d = distance[i] * (1.0 + cfg.distance_sigma * e[0])
        b = bearing[i] + cfg.bearing_sigma * e[1]
        if around is None:
            phi = rng.uniform(-np.pi, np.pi, n)
        else:
            at = around[:, rng.integers(around.shape[1], size=n)]
            phi = np.arctan2(at[1] - landmark_xy[i, 1], at[0] - landmark_xy[i, 0])
        return np.stack(poses_from_range_bearing(landmark_xy[i, 0], landmark_xy[i, 1], d, b, phi))
    width = 2 if method == "ranges" else 3
    # one group (the usual two or three landmarks): the same for every candidate, broadcast
    pick = np.array(groups).T if len(groups) == 1 else np.array(groups)[rng.integers(len(groups), size=n)].T
    e = rng.standard_normal((2 * width if method == "ranges" else width, n))  # (width, 1 or n) picks
    b = bearing[pick] + cfg.bearing_sigma * e[:width]
    xy = landmark_xy[pick].transpose(2, 0, 1)  # (2, width, 1 or n)
    if method == "ranges":
        return _two_ranges(xy, distance[pick] * (1.0 + cfg.distance_sigma * e[width:]), b)
    # one triple: its landmarks as floats, so that what depends on them alone is plain arithmetic
    l1, l2, l3 = landmark_xy[list(groups[0])].tolist() if len(groups) == 1 else (xy[:, 0], xy[:, 1], xy[:, 2])
    pose = np.stack(poses_from_three_bearings(l1, l2, l3, b[0], b[1], b[2]))
    return pose[:, np.isfinite(pose).all(axis=0)]  # degenerate geometry: NaN
