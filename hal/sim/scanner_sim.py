"""A simulated 2-D laser scanner in an occupancy map: ranges by sphere tracing
along each beam on the map's obstacle-distance field (vectorized over beams:
each step advances every beam by its distance to the nearest obstacle),
reflector flags where a beam ends on a marker, Gaussian range noise, max
range (no return: range 0, as the S300 reports), and people walking through
as moving circular occluders."""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ScannerConfig:
    angle_min: float = np.radians(-135.0)
    angle_increment: float = np.radians(0.5)
    beams: int = 541
    max_range: float = 30.0  # m
    range_sigma: float = 0.02  # m
    marker_radius: float = 0.05  # m: a beam ending this close to a marker returns a reflection
    people: int = 0  # moving occluders
    person_radius: float = 0.25  # m
    false_reflections: float = 0.0  # spurious reflective patches per scan (glossy surfaces, safety vests), Poisson mean
    false_patch: float = 0.1  # m: the width of one


def beam_angles(cfg: ScannerConfig):
    return cfg.angle_min + cfg.angle_increment * np.arange(cfg.beams)


def trace(grid, x, y, theta, angles, max_range, steps=80):
    """Ranges (m) of beams from (x, y) at headings theta + angles; max_range where nothing is hit."""
    dx, dy = np.cos(theta + angles), np.sin(theta + angles)
    t = np.zeros(angles.size)
    hit = np.zeros(angles.size, bool)
    field = grid.padded_field("obstacle", grid.off_map_pad(max_range))  # as the sensor model takes it
    eps = 0.5 * grid.resolution
    for _ in range(steps):  # each pass moves every beam; a beam stops within half a cell of a wall
        d = field.take(grid.padded_index(x + t * dx, y + t * dy))
        hit |= d < eps
        t = np.where(hit, t, np.minimum(t + np.maximum(d, eps), max_range))
        if np.all(hit | (t >= max_range)):
            break
    return np.where(hit, t, max_range)


class SimScanner:
    """`scan(pose, t)` -> a `scan` record (log format) from the true pose."""

    def __init__(self, grid, cfg=ScannerConfig(), seed=0):
        self.grid, self.cfg = grid, cfg
        self.rng = np.random.default_rng(seed)
        self.angles = beam_angles(cfg)
        h, w = grid.obstacle.shape
        free = grid.free_cells(cfg.person_radius)
        pick = free[self.rng.integers(len(free), size=cfg.people)] if cfg.people else np.zeros((0, 2), int)
        self.people = np.c_[grid.origin[0] + (pick[:, 1] + 0.5) * grid.resolution,
                            grid.origin[1] + (pick[:, 0] + 0.5) * grid.resolution]
        self.people_v = self.rng.normal(0.0, 0.5, (cfg.people, 2))

    def _false_reflections(self, r, seen):
        """Reflector flags of spurious patches: each a run of adjacent returning
        beams `false_patch` m wide at its range, around a random returning beam."""
        c = self.cfg
        out = np.zeros(r.size, bool)
        hits = np.flatnonzero(seen)
        for _ in range(self.rng.poisson(c.false_reflections) if c.false_reflections > 0 and hits.size else 0):
            b = hits[self.rng.integers(hits.size)]
            half = max(int(0.5 * c.false_patch / (r[b] * c.angle_increment)), 0)
            out[max(b - half, 0):b + half + 1] = True
        return out & seen

    def scan(self, pose, t):
        c, x, y, th = self.cfg, *pose
        r = trace(self.grid, x, y, th, self.angles, c.max_range)
        for k in range(len(self.people)):  # a few people: a loop over people, not beams
            px, py = self.people[k]
            ox, oy = px - x, py - y
            along = ox * np.cos(th + self.angles) + oy * np.sin(th + self.angles)
            perp2 = ox * ox + oy * oy - along**2
            inside = (along > 0) & (perp2 < c.person_radius**2)
            r = np.where(inside, np.minimum(r, along - np.sqrt(np.maximum(c.person_radius**2 - perp2, 0))), r)
        self.people += self.people_v / 10.0  # they walk on (assumes 10 Hz scans)
        ex, ey = x + r * np.cos(th + self.angles), y + r * np.sin(th + self.angles)
        marker_d = self.grid.padded_field("marker", np.inf).take(self.grid.padded_index(ex, ey))
        seen = r < c.max_range
        reflector = seen & (marker_d <= c.marker_radius + self.grid.resolution)
        reflector |= self._false_reflections(r, seen)
        noisy = np.where(seen, np.maximum(r + c.range_sigma * self.rng.standard_normal(r.size), 0.01), 0.0)
        return {"type": "scan", "t": t, "angle_min": c.angle_min, "angle_increment": c.angle_increment,
                "ranges": np.round(noisy, 3).tolist(), "reflector": reflector.astype(int).tolist()}
