"""Is a map nearly the same when turned? Then global localization may lock on the turned pose.

The obstacle distance field (clipped at `clip` m, so that open space does not
dominate) is turned by 90, 180 and 270 degrees about the centroid of the
obstacle cells and correlated with itself over the cells where both are on the
map (Pearson correlation). A map whose walls are the same turned by an angle
scores near 1 there: the TurtleBot3 world about 0.9 at 180 degrees; an office
floor scores well below. Computed on a grid of at most `side` cells a side.
"""

import math

import numpy as np

SYMMETRY_WARNING = 0.8  # a correlation above this is worth a warning


def rotational_symmetry(grid, clip=1.0, side=256):
    """{angle in degrees: correlation} for 90, 180 and 270 degrees (NaN where too little overlaps)."""
    h, w = grid.obstacle.shape
    k = max(1, math.ceil(max(h, w) / side))
    field = np.minimum(grid.obstacle_distance[::k, ::k], clip).astype(np.float64)
    ob = grid.obstacle[::k, ::k]
    out = {}
    if not ob.any():
        return {a: float("nan") for a in (90, 180, 270)}
    rows, cols = np.nonzero(ob)
    cr, cc = rows.mean(), cols.mean()
    r, c = np.indices(field.shape)
    for angle in (90, 180, 270):
        ca, sa = round(math.cos(math.radians(angle))), round(math.sin(math.radians(angle)))
        rr = np.rint(cr + ca * (r - cr) - sa * (c - cc)).astype(int)  # where each cell lands, turned
        rc = np.rint(cc + sa * (r - cr) + ca * (c - cc)).astype(int)
        inside = (rr >= 0) & (rr < field.shape[0]) & (rc >= 0) & (rc < field.shape[1])
        if inside.sum() < 100:
            out[angle] = float("nan")
            continue
        a, b = field[inside], field[rr[inside], rc[inside]]
        sd = a.std() * b.std()
        out[angle] = float(((a - a.mean()) * (b - b.mean())).mean() / sd) if sd > 0 else float("nan")
    return out


def symmetry_warning(grid, where="the map"):
    """One line when the map is nearly the same turned (see the module doc), else None."""
    scores = rotational_symmetry(grid)
    angle, score = max(((a, s) for a, s in scores.items() if s == s), key=lambda t: t[1], default=(None, 0.0))
    if angle is None or score < SYMMETRY_WARNING:
        return None
    return (f"{where} looks nearly the same turned by {angle} deg (correlation {score:.2f}): from a uniform start "
            f"the filter may settle on the turned pose; give the start with --initial-pose (or set_pose)")
