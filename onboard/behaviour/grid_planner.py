"""Routes on an occupancy map's free space, for the patrol task of a robot in a map.

The standable cells (known free, `clearance` m from any obstacle) are pooled
into cells of `cell` m (a coarse cell is free when every cell in it is), and a
breadth-first search over the coarse grid (8-connected, no corner cutting)
finds the shortest chain of free cells between two points of the largest
connected free part: a route of waypoints about 1 m apart that never crosses
an obstacle. The search is a
Python loop over at most a few ten thousand coarse cells, once, when the task
starts; nothing of it runs per cycle.
"""

import math
from collections import deque

import numpy as np

from onboard.behaviour.waypoints import patrol_waypoints
from onboard.errors import ConfigError

NEIGHBOURS = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]


def coarse_free(grid, clearance, cell):
    """(free (h, w) bool, k): coarse cells of k x k map cells that are all standable."""
    k = max(1, int(round(cell / grid.resolution)))
    fine = grid.standable(clearance)
    h, w = fine.shape[0] // k, fine.shape[1] // k
    if h == 0 or w == 0:
        raise ConfigError(f"the map is smaller than one {cell} m planning cell")
    return fine[:h * k, :w * k].reshape(h, k, w, k).all(axis=(1, 3)), k


def _bfs(free, start):
    """Parent links (dict) of the cells reachable from `start` on the free coarse grid."""
    h, w = free.shape
    parent = {start: None}
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        for dr, dc in NEIGHBOURS:
            n = (r + dr, c + dc)
            if not (0 <= n[0] < h and 0 <= n[1] < w) or n in parent or not free[n]:
                continue
            if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                continue  # a diagonal step may not cut a corner
            parent[n] = (r, c)
            queue.append(n)
    return parent


def _largest_component(free):
    """(K, 2) (row, col) of the largest connected part of the free coarse grid (as `_bfs`
    moves): a start in a pocket between obstacles would make a route of a few cells."""
    seen, best = np.zeros_like(free), []
    for rc in map(tuple, np.argwhere(free)):
        if seen[rc]:
            continue
        part = list(_bfs(free, rc))
        seen[tuple(np.array(part).T)] = True
        best = part if len(part) > len(best) else best
    return np.array(best)


def _nearest(cells, target):
    """The cell of `cells` (K, 2) nearest `target` (row, col)."""
    d = (cells[:, 0] - target[0]) ** 2 + (cells[:, 1] - target[1]) ** 2
    return tuple(int(v) for v in cells[int(np.argmin(d))])


def patrol_bounds(grid, clearance):
    """(xmin, xmax, ymin, ymax), m: where the patrol goes, the standable space's extent within
    the obstacles' extent. A map whose free space runs on past its outermost walls (Levine's
    PNG marks the whole outside free, 50 m of it) would otherwise send the robot where no
    beam of its scanner comes back, through space the map says nothing about."""
    xmin, xmax, ymin, ymax = grid.free_bounds(clearance)
    walls = grid.obstacle_bounds()
    if walls is None:
        return xmin, xmax, ymin, ymax
    inner = (max(xmin, walls[0]), min(xmax, walls[1]), max(ymin, walls[2]), min(ymax, walls[3]))
    return inner if inner[0] < inner[1] and inner[2] < inner[3] else (xmin, xmax, ymin, ymax)


def patrol_route(grid, clearance=0.2, cell=0.25, spacing=1.0):
    """A closed route of waypoints (x, y) m: from the free space's one end to the other along
    its long axis and back, on the free space within `patrol_bounds` (see the module doc)."""
    free, k = coarse_free(grid, clearance, cell)
    size = k * grid.resolution
    x0, y0 = grid.origin
    bounds = patrol_bounds(grid, clearance)
    xs, ys = x0 + (np.arange(free.shape[1]) + 0.5) * size, y0 + (np.arange(free.shape[0]) + 0.5) * size
    free &= ((ys >= bounds[2]) & (ys <= bounds[3]))[:, None] & ((xs >= bounds[0]) & (xs <= bounds[1]))[None, :]
    if not free.any():
        raise ConfigError(f"no place in the map is {clearance} m from every obstacle: nowhere to patrol")
    cells = _largest_component(free)

    def to_cell(x, y):
        return ((y - y0) / size - 0.5, (x - x0) / size - 0.5)

    def to_xy(rc):
        return (x0 + (rc[1] + 0.5) * size, y0 + (rc[0] + 0.5) * size)

    a_xy, b_xy = patrol_waypoints(bounds)
    a = _nearest(cells, to_cell(*a_xy))
    parent = _bfs(free, a)
    reach = np.array(list(parent))
    b = _nearest(reach, to_cell(*b_xy))
    path = [b]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    path.reverse()  # a ... b
    step = max(1, int(round(spacing / size)))
    keep = path[::step] + ([path[-1]] if (len(path) - 1) % step else [])
    route = [to_xy(rc) for rc in keep]
    if len(route) == 1:
        return route
    return route + route[-2:0:-1]  # and back


def nearest_standable(grid, x, y, clearance=0.2):
    """The centre of the standable cell nearest (x, y), m."""
    cells = grid.free_cells(clearance)
    if len(cells) == 0:
        raise ConfigError(f"no place in the map is {clearance} m from every obstacle")
    r, c = _nearest(cells, ((y - grid.origin[1]) / grid.resolution, (x - grid.origin[0]) / grid.resolution))
    return grid.origin[0] + (c + 0.5) * grid.resolution, grid.origin[1] + (r + 0.5) * grid.resolution


def route_heading(route):
    """The heading (rad) from a route's first waypoint to its second."""
    if len(route) < 2:
        return 0.0
    (ax, ay), (bx, by) = route[0], route[1]
    return math.atan2(by - ay, bx - ax)
