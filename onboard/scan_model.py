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
evenly spaced beams are used. Vectorized over particles and beams.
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


def scan_log_likelihood(poses, angles, ranges, reflector, grid, cfg: ScanModelConfig):
    """log p(z | x, m) for poses (3, N), one scan: beam angles (B,) rad in the scanner
    frame, ranges (B,) m, reflector (B,) bool. Returns (N,)."""
    keep = subsample(len(ranges), cfg.max_beams)
    a, r, refl = np.asarray(angles)[keep], np.asarray(ranges)[keep], np.asarray(reflector, bool)[keep]
    ok = np.isfinite(r) & (r > 0) & (r < cfg.max_range)
    a, r, refl = a[ok], r[ok], refl[ok]
    n = poses.shape[1]
    if r.size == 0:
        return np.zeros(n)
    lx, ly, lth = cfg.laser_pose
    c, s = np.cos(poses[2]), np.sin(poses[2])
    ox = poses[0] + c * lx - s * ly  # the scanner in the map, per particle
    oy = poses[1] + s * lx + c * ly
    # endpoints by the angle-sum identities: no cos or sin over particles x beams
    bx, by = r * np.cos(a + lth), r * np.sin(a + lth)  # (B,) in the robot's heading frame
    ex = ox[:, None] + c[:, None] * bx[None, :] - s[:, None] * by[None, :]
    ey = oy[:, None] + s[:, None] * bx[None, :] + c[:, None] * by[None, :]
    flat = grid.padded_index(ex, ey)  # off the map: the pad, far from everything
    d_hit = grid.padded_field("obstacle", cfg.max_range).take(flat)
    norm = 1.0 / (math.sqrt(2 * math.pi) * cfg.sigma_hit)
    p_hit = cfg.z_hit * norm * np.exp(-0.5 * (d_hit / cfg.sigma_hit) ** 2) + cfg.z_rand / cfg.max_range
    logp = np.log(p_hit).sum(axis=1)
    if cfg.use_markers and refl.any() and np.isfinite(grid.marker_distance).any():
        d_b = grid.padded_field("marker", cfg.max_range).take(flat[:, refl])
        log_pb = -0.5 * (d_b / cfg.sigma_b) ** 2 - math.log(math.sqrt(2 * math.pi) * cfg.sigma_b)
        logp += (math.log(cfg.gamma) + log_pb).sum(axis=1)
    return logp
