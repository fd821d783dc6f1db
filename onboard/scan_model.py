"""The laser likelihood-field model (AMCL's) with the reflective-marker correction.

For a particle's pose, each used beam's endpoint is projected into the map;
d_hit is the distance from the endpoint to the nearest obstacle (the
precomputed likelihood field), and
  p_hit(z) = z_hit * N(d_hit; 0, sigma_hit^2) + z_rand / max_range.
For a beam flagged as a reflector, d_b is the distance from its endpoint to
the nearest marker and
  p_b(z) = N(d_b; 0, sigma_b^2).
The paper's combination p(z | x, m) = prod_k p_hit(z_k) * prod_k gamma p_b(z_k)
(the second product over the reflector beams) is evaluated in log space:
  log p = sum_k log p_hit + sum_{k reflector} (log gamma + log p_b).
We read gamma as a weight per reflector beam: gamma > 1 rewards poses that
put a reflection on a marker, and sigma_b sets how close it must land.
Beams at max range carry no endpoint and are skipped, as in AMCL; `max_beams`
evenly spaced beams are used. Both terms are precomputed per map cell
(`log_fields`), so an update is endpoint arithmetic and two lookups,
vectorized over particles and beams.
"""

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ScanModelConfig:
    z_hit: float = 0.95
    z_rand: float = 0.05
    sigma_hit: float = 0.2  # m
    max_range: float = 30.0  # m
    max_beams: int = 60
    use_markers: bool = True
    gamma: float = 2.0
    sigma_b: float = 0.1  # m
    laser_pose: tuple = (0.0, 0.0, 0.0)  # the scanner in the robot frame (x, y, yaw)

    def validate(self):
        for name in ("sigma_hit", "max_range", "gamma", "sigma_b"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.max_beams < 1:
            raise ValueError("max_beams must be >= 1")


def subsample(n_beams, max_beams):
    """Indices of `max_beams` evenly spaced beams out of n_beams."""
    if n_beams <= max_beams:
        return np.arange(n_beams)
    return np.round(np.linspace(0, n_beams - 1, max_beams)).astype(np.intp)


def used_beams(ranges, cfg: ScanModelConfig):
    """Indices of the beams the model uses: `max_beams` evenly spaced ones, less
    those without an endpoint (no return, or at max range)."""
    keep = subsample(len(ranges), cfg.max_beams)
    r = np.asarray(ranges, float)[keep]
    return keep[np.isfinite(r) & (r > 0) & (r < cfg.max_range)]


def scan_log_likelihood(poses, angles, ranges, reflector, grid, cfg: ScanModelConfig):
    """log p(z | x, m) for poses (3, N), one scan: beam angles (B,) rad in the scanner
    frame, ranges (B,) m, reflector (B,) bool. Returns (N,)."""
    use = used_beams(ranges, cfg)
    a, r, refl = np.asarray(angles)[use], np.asarray(ranges, float)[use], np.asarray(reflector, bool)[use]
    n = poses.shape[1]
    if r.size == 0:
        return np.zeros(n)
    lx, ly, lth = cfg.laser_pose
    c, s = np.cos(poses[2]), np.sin(poses[2])
    # the scanner in the map per particle, in the padded grid's cell units
    ox, oy = grid.padded_cells(poses[0] + c * lx - s * ly, poses[1] + s * lx + c * ly)
    # endpoints by the angle-sum identities (no cos or sin over particles x beams),
    # computed in cell units and in place: the update is bound by memory traffic
    bx, by = r * np.cos(a + lth) / grid.resolution, r * np.sin(a + lth) / grid.resolution  # (B,)
    ex = np.multiply.outer(c, bx)
    ex -= np.multiply.outer(s, by)
    ex += ox[:, None]
    ey = np.multiply.outer(s, bx)
    ey += np.multiply.outer(c, by)
    ey += oy[:, None]
    flat = grid.padded_index_of_cells(ex, ey)  # off the map: the pad, far from everything
    log_hit, log_marker = log_fields(grid, cfg)
    logp = log_hit.take(flat).sum(axis=1)
    if cfg.use_markers and refl.any() and np.isfinite(grid.marker_distance).any():
        logp += log_marker.take(flat[:, refl]).sum(axis=1)
    return logp


def log_fields(grid, cfg: ScanModelConfig):
    """log p_hit and log(gamma p_b) for every cell of the padded map (flat), from its
    distance fields: the per-beam terms are then lookups, as AMCL's precomputed
    likelihood field, with no exp or log over particles x beams. Cached on the
    map per model parameters."""
    key = (cfg.z_hit, cfg.z_rand, cfg.sigma_hit, cfg.max_range, cfg.gamma, cfg.sigma_b)
    cache = grid.__dict__.setdefault("_log_fields", {})
    if key not in cache:
        d_hit = grid.padded_field("obstacle", cfg.max_range)
        norm = 1.0 / (math.sqrt(2 * math.pi) * cfg.sigma_hit)
        p_hit = cfg.z_hit * norm * np.exp(-0.5 * (d_hit / cfg.sigma_hit) ** 2) + cfg.z_rand / cfg.max_range
        d_b = grid.padded_field("marker", cfg.max_range)
        log_pb = -0.5 * (d_b / cfg.sigma_b) ** 2 - math.log(math.sqrt(2 * math.pi) * cfg.sigma_b)
        cache[key] = (np.log(p_hit), math.log(cfg.gamma) + log_pb)
    return cache[key]
