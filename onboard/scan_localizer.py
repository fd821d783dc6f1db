"""MCL on laser scans (the reflective-marker system) on the shared particle
machinery: motion update (onboard.motion_model), likelihood field with the
marker correction (onboard.scan_model), importance weights, resampling after
every scan, and augmented-MCL recovery:
smoothed averages of the per-beam likelihood, w_slow and w_fast, and random
poses injected in free space with probability max(0, 1 - w_fast / w_slow)
(Thrun, Burgard and Fox, Probabilistic Robotics, table 8.3)."""

from dataclasses import dataclass

import numpy as np

from onboard.config import EstimateConfig, MotionNoise
from onboard.estimate import best_cluster_estimate
from onboard.particle_filter import ParticleFilter
from onboard.scan_model import ScanModelConfig, scan_log_likelihood, used_beams


@dataclass(frozen=True)
class ScanFilterConfig:
    particles: int = 10000
    motion: MotionNoise = MotionNoise()
    model: ScanModelConfig = ScanModelConfig()
    alpha_slow: float = 0.001  # smoothing of the long-term likelihood average
    alpha_fast: float = 0.1  # and of the short-term one
    recovery: bool = True  # augmented MCL's random injection
    estimate: EstimateConfig = EstimateConfig(cluster_cell=0.5)


class ScanLocalizer:
    def __init__(self, grid, cfg=ScanFilterConfig(), seed=0):
        self.grid, self.cfg = grid, cfg
        self.rng = np.random.default_rng(seed)
        h, w = grid.obstacle.shape
        x0, y0 = grid.origin
        self.pf = ParticleFilter(cfg.particles, self.rng, (x0, x0 + w * grid.resolution, y0, y0 + h * grid.resolution),
                                 initial_probability=1.0 / cfg.particles)
        self.free = np.argwhere(grid.obstacle_distance > 0.2)  # cells a robot can stand in (m from walls)
        self.w_slow = self.w_fast = None
        self.injected = 0
        self.last_t = None

    def reset_gaussian(self, pose, sigma_xy=0.2, sigma_theta=0.1):
        self.pf.reset_gaussian(*pose, sigma_xy, sigma_theta)
        self.pf.p[:] = 1.0 / self.pf.n

    def odometry(self, t, dx, dy, dtheta):
        dt = 0.0 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        self.pf.predict(dx, dy, dtheta, dt, self.cfg.motion)

    def scan(self, rec):
        """One `scan` record (log format). Returns the estimate."""
        c = self.cfg
        ranges = np.asarray(rec["ranges"], float)
        angles = rec["angle_min"] + rec["angle_increment"] * np.arange(ranges.size)
        reflector = np.asarray(rec["reflector"], bool)
        beams = len(used_beams(ranges, c.model))
        if beams == 0:  # nothing in range: no evidence, the particles stay as they are
            return self.estimate()
        logl = scan_log_likelihood(self.pf.pose, angles, ranges, reflector, self.grid, c.model)
        w_avg = self.pf.weight(logl) / beams  # log of the mean likelihood, per beam
        if self.w_slow is None:
            self.w_slow = self.w_fast = w_avg
        self.w_slow += c.alpha_slow * (w_avg - self.w_slow)  # smoothed in log space (per-beam geometric mean)
        self.w_fast += c.alpha_fast * (w_avg - self.w_fast)
        self.pf.resample_uniform()
        if c.recovery:
            self._inject(max(0.0, 1.0 - np.exp(beams * (self.w_fast - self.w_slow))))
        return self.estimate()

    def _inject(self, probability):
        k = int(self.rng.binomial(self.pf.n, min(probability, 1.0)))
        if k == 0:
            return
        cells = self.free[self.rng.integers(len(self.free), size=k)]
        idx = self.rng.choice(self.pf.n, size=k, replace=False)
        g = self.grid
        self.pf.pose[0, idx] = g.origin[0] + (cells[:, 1] + self.rng.random(k)) * g.resolution
        self.pf.pose[1, idx] = g.origin[1] + (cells[:, 0] + self.rng.random(k)) * g.resolution
        self.pf.pose[2, idx] = self.rng.uniform(-np.pi, np.pi, k)
        self.injected += k

    def estimate(self):
        return best_cluster_estimate(self.pf.pose, self.pf.p, self.pf.carpet, self.cfg.estimate)
