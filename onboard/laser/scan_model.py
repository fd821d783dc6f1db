"""The laser likelihood-field model (AMCL's) with the reflective-marker correction.

For a particle's pose, each used beam's endpoint is projected into the map;
d_hit is the distance from the endpoint to the nearest obstacle (the
precomputed likelihood field), and
  p_hit(z) = z_hit * N(d_hit; 0, sigma_hit^2) + z_rand / max_range.
For a beam flagged as a reflector, d_b is the distance from its endpoint to
the nearest marker and
  p_b(z) = N(d_b; 0, sigma_b^2).
Two readings of how the paper merges the terms (`combination`):
- "product", the paper's formula as written, p(z | x, m) = prod_k p_hit(z_k)
  * prod_k gamma p_b(z_k), the second product over the reflector beams, in log
  space: log p = sum_k log p_hit + sum_{k reflector} (log gamma + log p_b).
  Every particle sees the same reflector beams, so gamma^(their number) is
  one factor for the whole set: it cancels when the weights are normalised
  and only sigma_b shapes the posterior.
- "mixture": a reflector beam's likelihood is p_hit + gamma p_b, the way
  AMCL mixes z_hit and z_rand: gamma weighs a reflection landing on a marker
  against it landing on a plain wall, and a reflection from something that
  is not a marker costs a factor, not the whole particle set.
Beams at max range carry no endpoint and are skipped, as in AMCL; `max_beams`
evenly spaced beams are used, and the marker correction applies to one beam
per marker seen, the middle of each run of adjacent reflector-flagged beams
(`marker_beams`): the second product runs over markers seen, not over the
twenty-odd beams one marker reflects. The terms are precomputed per map cell
(`log_fields`), so an update is endpoint arithmetic and two lookups,
vectorized over particles and beams.
"""

import math
from dataclasses import dataclass

import numpy as np


COMBINATIONS = ("product", "mixture")
EFFECTIVE_BEAMS = 10.0  # chosen by measurement on the shared real logs: 95 % of errors inside the cloud's 95 % ellipsoid (docs/results/laser-logs.md)


@dataclass(frozen=True)
class ScanModelConfig:
    z_hit: float = 0.95
    z_rand: float = 0.05
    sigma_hit: float = 0.1  # m: on the shared real logs (5 cm maps) 0.1 keeps 97 % of scans within 20 cm, 0.2 94 %
    max_range: float = 30.0  # m
    max_beams: int = 60
    use_markers: bool = True
    gamma: float = 5.0  # the mixture's weight of a reflection on a marker (docs/results/markers)
    sigma_b: float = 0.1  # m
    # "mixture" (default) or the paper's "product" (see the module's docstring): a spurious
    # reflection (a glossy surface, a safety vest) costs the product the particles that are right
    combination: str = "mixture"
    laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the scanner in the robot frame (m, m, rad)
    # Neighbouring beams are not independent (one wall, one error in the map or the pose): the
    # likelihood field's part of a scan's log-likelihood counts as this many independent beams,
    # scaled by effective_beams / beams used (0: every beam independent); marker terms are not (`tempering`)
    effective_beams: float = EFFECTIVE_BEAMS

    def validate(self):
        for name in ("sigma_hit", "max_range", "gamma", "sigma_b"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if not self.effective_beams >= 0:
            raise ValueError("effective_beams must be >= 0 (0: no tempering)")
        if self.combination not in COMBINATIONS:
            raise ValueError(f"combination must be one of {', '.join(COMBINATIONS)}, got '{self.combination}'")
        if self.max_beams < 1:
            raise ValueError("max_beams must be >= 1")


def subsample(n_beams, max_beams):
    """Indices of `max_beams` evenly spaced beams out of n_beams."""
    if n_beams <= max_beams:
        return np.arange(n_beams)
    return np.round(np.linspace(0, n_beams - 1, max_beams)).astype(np.intp)


def marker_beams(reflector):
    """The beams that stand for the markers seen: the middle beam of each run of
    adjacent reflector-flagged beams. A marker at 1 m spans some twenty of the
    S300's 0.5 deg beams, which are one sighting of one marker, not twenty
    independent measurements."""
    r = np.asarray(reflector, bool).astype(np.int8)
    edges = np.diff(np.r_[0, r, 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return (starts + ends - 1) // 2


@dataclass(frozen=True)
class Beams:
    """The beams of one scan the model uses (`select_beams`): `angles` (B,) rad,
    scanner frame, `ranges` (B,) m, and `marker` (B,) bool, the beams that stand
    for a marker seen. Chosen once per scan, read by every term."""

    angles: np.ndarray
    ranges: np.ndarray
    marker: np.ndarray

    def __len__(self):
        return len(self.ranges)


def select_beams(angles, ranges, reflector, cfg: ScanModelConfig):
    """`max_beams` evenly spaced beams plus, with markers on, one beam per marker seen
    (`marker_beams`; the subsample would mostly miss them), less those without an
    endpoint (no return, or at max range). A Beams."""
    r = np.asarray(ranges, float)
    markers = marker_beams(reflector) if cfg.use_markers else np.zeros(0, np.intp)
    keep = np.union1d(subsample(len(r), cfg.max_beams), markers)
    keep = keep[np.isfinite(r[keep]) & (r[keep] > 0) & (r[keep] < cfg.max_range)]
    return Beams(np.asarray(angles, float)[keep], r[keep], np.isin(keep, markers))


def endpoint_index(poses, angles, ranges, grid, cfg: ScanModelConfig):
    """Flat indices into the padded map (`grid.padded_field`) of the endpoints of
    beams at `angles` (B,) rad, scanner frame, with `ranges` (B,) m, from poses
    (3, N): (N, B). Off the map an endpoint lands in the pad."""
    lx, ly, lth = cfg.laser_pose
    c, s = np.cos(poses[2]), np.sin(poses[2])
    # the scanner in the map per particle, in the padded grid's cell units
    ox, oy = grid.padded_cells(poses[0] + c * lx - s * ly, poses[1] + s * lx + c * ly)
    # endpoints by the angle-sum identities (no cos or sin over particles x beams),
    # computed in cell units and in place: the update is bound by memory traffic
    bx, by = ranges * np.cos(angles + lth) / grid.resolution, ranges * np.sin(angles + lth) / grid.resolution
    ex = np.multiply.outer(c, bx)
    ex -= np.multiply.outer(s, by)
    ex += ox[:, None]
    ey = np.multiply.outer(s, bx)
    ey += np.multiply.outer(c, by)
    ey += oy[:, None]
    return grid.padded_index_of_cells(ex, ey)


def scan_log_likelihood(poses, beams, grid, cfg: ScanModelConfig, parts=False):
    """log p(z | x, m) for poses (3, N), one scan's `beams` (`select_beams`).
    Returns (N,); with `parts`, the likelihood field's sum and what the markers
    add to it apart: ((N,), (N,))."""
    n = poses.shape[1]
    if len(beams) == 0:
        return (np.zeros(n), np.zeros(n)) if parts else np.zeros(n)
    flat = endpoint_index(poses, beams.angles, beams.ranges, grid, cfg)
    log_hit, log_marker = log_fields(grid, cfg)
    hit = log_hit.take(flat).sum(axis=1).astype(np.float64)  # float32 fields and sums (pairwise: ~1e-7 relative)
    marker = np.zeros(n)
    if beams.marker.any() and np.isfinite(grid.marker_distance).any():
        marker = log_marker.take(flat[:, beams.marker]).sum(axis=1).astype(np.float64)
    return (hit, marker) if parts else hit + marker


def tempering(n_beams, cfg: ScanModelConfig):
    """The exponent the likelihood field's part of a scan's log-likelihood is scaled by:
    effective_beams / n_beams (at most 1). The marker terms are not scaled: each is one
    sighting of one marker already (`marker_beams`), not one of many correlated beams."""
    if cfg.effective_beams <= 0 or n_beams <= 0:
        return 1.0
    return min(1.0, cfg.effective_beams / n_beams)


def tempered_log_likelihood(poses, beams, grid, cfg: ScanModelConfig):
    """log p(z | x, m) for poses (3, N) with the likelihood field tempered (`tempering`):
    (tempered total (N,), the likelihood field's untempered sum (N,))."""
    hit, marker = scan_log_likelihood(poses, beams, grid, cfg, parts=True)
    return tempering(len(beams), cfg) * hit + marker, hit


def _marker_terms(log_p_hit, d_b, cfg: ScanModelConfig):
    """What a reflector beam adds to log p_hit, per cell: log(gamma p_b) for the
    product, log(p_hit + gamma p_b) - log p_hit for the mixture."""
    log_gamma_pb = math.log(cfg.gamma) - 0.5 * (d_b / cfg.sigma_b) ** 2 - math.log(math.sqrt(2 * math.pi) * cfg.sigma_b)
    if cfg.combination == "product":
        return log_gamma_pb
    return np.logaddexp(log_p_hit, log_gamma_pb) - log_p_hit


def marker_fit(poses, weights, beams, grid, cfg: ScanModelConfig):
    """How well a weighted particle set explains a scan's reflections (`beams`, from
    `select_beams`), in [0, 1]: the weighted mean over particles of the mean over
    marker beams of exp(-0.5 (d_b / sigma_b)^2) (1 with every reflection on a
    marker). NaN when the scan has no usable marker beam."""
    m = beams.marker
    if not m.any() or not np.isfinite(grid.marker_distance).any():
        return float("nan")
    flat = endpoint_index(poses, beams.angles[m], beams.ranges[m], grid, cfg)
    d_b = grid.padded_field("marker", cfg.max_range).take(flat)
    s = np.exp(-0.5 * (d_b / cfg.sigma_b) ** 2).mean(axis=1)
    return float(s @ weights / weights.sum())


def log_fields(grid, cfg: ScanModelConfig):
    """log p_hit and the reflector beam's term (`_marker_terms`) for every cell of the
    padded map (flat), from its distance fields: the per-beam terms are then
    lookups, as AMCL's precomputed likelihood field, with no exp or log over
    particles x beams. Cached on the map per model parameters."""
    key = (cfg.z_hit, cfg.z_rand, cfg.sigma_hit, cfg.max_range, cfg.gamma, cfg.sigma_b, cfg.combination)
    cache = grid.__dict__.setdefault("_log_fields", {})
    if key not in cache:
        d_hit = grid.padded_field("obstacle", grid.off_map_pad(cfg.max_range))
        norm = 1.0 / (math.sqrt(2 * math.pi) * cfg.sigma_hit)
        p_hit = cfg.z_hit * norm * np.exp(-0.5 * (d_hit / cfg.sigma_hit) ** 2) + cfg.z_rand / cfg.max_range
        log_p_hit = np.log(p_hit)
        cache[key] = (log_p_hit, _marker_terms(log_p_hit, grid.padded_field("marker", cfg.max_range), cfg))
    return cache[key]
