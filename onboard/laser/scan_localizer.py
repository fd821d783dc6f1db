"""MCL on laser scans (the reflective-marker system) on the shared particle
machinery: motion update (onboard.filter.motion_model), likelihood field with the
marker correction (onboard.laser.scan_model), importance weights, resampling after
every update (optionally KLD-sampled), and augmented-MCL recovery:
smoothed averages of the per-beam likelihood, w_slow and w_fast, and random
poses injected in free space with probability max(0, 1 - w_fast / w_slow)
(Thrun, Burgard and Fox, Probabilistic Robotics, table 8.3). The averages are
of the likelihood field's per-beam geometric mean, without the marker terms:
a scan's number of reflector beams changes from scan to scan and would read
as a change of fit.

Our addition, as the legged filter reseeds from landmarks (sensor resetting):
when the set explains the reflections it sees badly (`marker_fit`, smoothed),
some particles are replaced by poses drawn from the reflections, each one
putting a reflector beam's endpoint on some marker (a random marker, a random
heading, placed at the beam's range from it), kept where the robot can stand.
Augmented MCL alone cannot do this for a filter that starts wrong: its
long-term average starts from the first, already bad, scans."""

import dataclasses
import math

import numpy as np

from onboard.angles import wrap_angle
from onboard.errors import ConfigError, LogError
from onboard.laser.challengers import Challengers
from onboard.laser.config import ScanFilterConfig
from onboard.logs.records import SCAN, is_finite_number
from onboard.filter.estimate import best_cluster_estimate
from onboard.filter.motion_model import compose
from onboard.filter.particle_filter import AugmentedMcl, ParticleFilter, log_mean_exp
from onboard.filter.particle_filter import low_variance_resample, reseed_count
from onboard.laser.scan_model import marker_fit, select_beams, tempered_log_likelihood


MAX_DT = 1.0  # s: a larger gap between odometry records (clock jump) counts as this
GLOBAL_BLOCK_CELLS = 2_000_000  # pose x beam endpoints scored at a time by the global start
REFINE_SIGMA_XY, REFINE_SIGMA_THETA = 0.5, 0.2  # m, rad: the first refinement's jitter (halved each round)


def scan_arrays(rec):
    """Beam angles (rad), ranges (m; NaN where unusable) and reflector flags of a
    `scan` record, or ValueError naming what is wrong with it."""
    try:
        ranges = np.asarray(rec["ranges"], float)
        reflector = np.asarray(rec["reflector"], float)
        a0, da = float(rec["angle_min"]), float(rec["angle_increment"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"malformed scan: {e}") from None
    if ranges.ndim != 1 or reflector.shape != ranges.shape:
        raise ValueError(f"scan has {ranges.size} ranges and {reflector.size} reflector flags")
    if not (math.isfinite(a0) and math.isfinite(da)):
        raise ValueError("scan angles are not finite")
    ranges = np.where(np.isfinite(ranges) & (ranges >= 0), ranges, np.nan)  # NaN: no endpoint (select_beams)
    return a0 + da * np.arange(ranges.size), ranges, reflector > 0


class ScanLocalizer:
    """Laser localization in an occupancy map: `odometry(...)` and `scan(record)` as
    inputs arrive, `estimate()` any time (the runtime's localizer interface)."""

    sensor = SCAN  # onboard.filter.interface.Localizer: `sense` reads `scan` records

    def __init__(self, grid, cfg=ScanFilterConfig(), seed=0):
        self.grid, self.cfg = grid, cfg
        self.rng = np.random.default_rng(seed)
        h, w = grid.obstacle.shape
        x0, y0 = grid.origin
        self.pf = ParticleFilter(cfg.particles, self.rng, (x0, x0 + w * grid.resolution, y0, y0 + h * grid.resolution),
                                 initial_probability=1.0 / cfg.particles, kld=cfg.kld)
        self.standable = grid.standable(cfg.clearance)  # where recovery poses go
        self.free = np.argwhere(self.standable)
        self.augmented = AugmentedMcl(cfg.augmented)
        self.challengers = Challengers(cfg.challengers, self.rng, self.pf.carpet)
        self.recoveries = 0  # times the challengers took over
        self.injected = 0  # augmented MCL's random poses
        self.reseeded = 0  # poses drawn from reflections
        self.marker_fit = 1.0  # smoothed
        self.updates = 0  # scans that updated the filter
        self.skipped = 0  # scans that came before the robot had moved update_min_d or update_min_a
        self.last_t = None
        self._travel = self._turn = 0.0  # since the last update
        self.reset_uniform()

    def reset_uniform(self):
        """Global localization: poses uniform over where the robot can stand, any heading;
        the next scan picks them from `global_candidates` (`_start_from_candidates`)."""
        self.pf.reset_to(self._free_poses(self.pf.max_particles))
        self.updates, self.marker_fit, self._estimate = 0, 1.0, self.estimate()
        self._global_start, self._searching = True, True
        self.challengers.active = False

    def _start_from_candidates(self, beams):
        """Coarse to fine: the particle set drawn from `global_candidates` scored on this scan."""
        self.pf.pose[:] = self._candidates(beams, self.pf.n)
        self.pf.p[:] = 1.0 / self.pf.n

    def _candidates(self, beams, n):
        """n poses drawn (systematic resampling) by their tempered likelihood on this scan from
        `global_candidates` poses uniform over the free space and, coarse to fine, jittered
        copies of the best of them (`global_refine_*`), scored in blocks (the beam endpoints
        of all at once would not fit in memory)."""
        c = self.cfg
        poses = self._free_poses(max(c.global_candidates, n))
        logw = self._score(poses, beams)
        sigma_xy, sigma_theta = REFINE_SIGMA_XY, REFINE_SIGMA_THETA
        top = min(c.global_refine_top, poses.shape[1])
        for _ in range(c.global_refine_rounds if top and c.global_refine_copies else 0):
            best = np.argpartition(-logw, top - 1)[:top]
            closer = np.repeat(poses[:, best], c.global_refine_copies, axis=1)
            closer[:2] += self.rng.normal(0.0, sigma_xy, (2, closer.shape[1]))
            closer[2] = wrap_angle(closer[2] + self.rng.normal(0.0, sigma_theta, closer.shape[1]))
            poses, logw = np.concatenate([poses, closer], axis=1), np.concatenate([logw, self._score(closer, beams)])
            sigma_xy, sigma_theta = sigma_xy / 2, sigma_theta / 2
        return poses[:, low_variance_resample(np.exp(logw - logw.max()), self.rng, n)]

    def _score(self, poses, beams):
        """The tempered scan log-likelihood of each pose (3, k), in blocks of GLOBAL_BLOCK_CELLS endpoints."""
        block = max(1, GLOBAL_BLOCK_CELLS // max(len(beams), 1))
        return np.concatenate([tempered_log_likelihood(poses[:, i:i + block], beams, self.grid, self.cfg.model)[0]
                               for i in range(0, poses.shape[1], block)])

    def spread(self, sigma_xy, sigma_theta):
        """Widen the particle set (m, rad)."""
        self.pf.spread(sigma_xy, sigma_theta)

    def reset(self, pose=None, sigma_xy=0.2, sigma_theta=0.1):
        """Forget everything: global localization, or a Gaussian around `pose` (x, y, theta)."""
        if pose is None:
            self.reset_uniform()
        else:
            self.reset_gaussian(pose, sigma_xy, sigma_theta)

    def reset_gaussian(self, pose, sigma_xy=0.2, sigma_theta=0.1):
        """A Gaussian cloud around `pose` (x, y, theta), as AMCL's initial pose: no global start,
        no search (a challenger only if augmented MCL asks for one)."""
        self.pf.reset_gaussian(*pose, sigma_xy, sigma_theta)
        self.pf.p[:] = 1.0 / self.pf.n
        self.updates, self.marker_fit, self._estimate = 0, 1.0, self.estimate()
        self._global_start, self._searching = False, False
        self.challengers.active = False

    @property
    def bounds(self):
        """Where the robot can stand (xmin, xmax, ymin, ymax), m: the free cells' extent."""
        return self.grid.free_bounds(self.cfg.clearance)

    def state(self) -> dict:
        """A snapshot a replay on other arithmetic re-synchronizes from (onboard.filter.interface)."""
        return {**self.pf.state(), "marker_fit": float(self.marker_fit), "travel": float(self._travel),
                "turn": float(self._turn), "w": self.augmented.state()}

    def restore(self, state):
        """Take a `state()` snapshot; ValueError naming the field when it is not one (and
        then nothing is changed)."""
        scalars = [state.get(k) for k in ("marker_fit", "travel", "turn")]
        if not all(is_finite_number(v) for v in scalars):
            raise ValueError("'marker_fit', 'travel' and 'turn' must be finite numbers")
        AugmentedMcl.check(state.get("w"))
        self.pf.restore(state)  # checks its own fields before it changes anything
        self.marker_fit, self._travel, self._turn = (float(v) for v in scalars)
        self.augmented.restore(state.get("w"))
        self._estimate = self.estimate()

    def counters(self):
        """Counters for the runtime's stats."""
        return {"scans_used": self.updates, "scans_skipped": self.skipped, "injected": self.injected,
                "reseeded": self.reseeded, "recoveries": self.recoveries, "particles": self.pf.n}

    def odometry(self, t, dx, dy, dtheta):
        """Robot-frame displacement (m, m, rad) since the previous odometry input, at time t (s)."""
        dt = 0.0 if self.last_t is None else min(max(t - self.last_t, 0.0), MAX_DT)
        self.last_t = t
        self._travel += math.hypot(dx, dy)
        self._turn += abs(dtheta)
        e = self._estimate  # between updates the estimate follows odometry, as AMCL's odom -> map transform does
        x, y, theta = compose(e.x, e.y, e.theta, dx, dy, dtheta)
        self._estimate = dataclasses.replace(e, x=float(x), y=float(y), theta=float(theta))
        self.pf.predict(dx, dy, dtheta, dt, self.cfg.motion)
        self.challengers.predict(dx, dy, dtheta, dt, self.cfg.motion)

    @property
    def fit(self):
        """No measure for the safety monitor: the marker fit only speaks of the reflections."""
        return None

    def set_condition(self, condition):
        raise ConfigError("conditions are the landmark filter's; a laser robot has none")

    def sense(self, t, record):
        """A `scan` record (the interface's sensor update); LogError for a scan it cannot read."""
        try:
            return self.scan(record)
        except ValueError as e:
            raise LogError(f"scan at t={t:.3f}: {e}") from None

    def scan(self, rec):
        """One `scan` record (log format). Returns the estimate. As AMCL, a scan
        updates the filter only once the robot has moved update_min_d or turned
        update_min_a since the last update (the first scan always does)."""
        c = self.cfg
        angles, ranges, reflector = scan_arrays(rec)  # a malformed scan raises ValueError before anything changes
        if self.updates and self._travel < c.update_min_d and self._turn < c.update_min_a:
            self.skipped += 1
            return self._estimate
        self._travel = self._turn = 0.0
        self.updates += 1
        beams = select_beams(angles, ranges, reflector, c.model)  # chosen once, read by every term below
        if len(beams) == 0:  # nothing in range: no evidence, the particles stay as they are
            return self._estimate
        if self._global_start and c.global_candidates > self.pf.n:
            self._start_from_candidates(beams)  # this scan's evidence is in the chosen set: no second weighting
        tempered, hit = tempered_log_likelihood(self.pf.pose, beams, self.grid, c.model)
        w_avg = log_mean_exp(hit) / len(beams)  # the likelihood field's mean, per beam (log)
        if not self._global_start:
            self.pf.weight(tempered)
        self._global_start = False
        fit = marker_fit(self.pf.pose, self.pf.p, beams, self.grid, c.model) if c.reseed.enabled else float("nan")
        if math.isfinite(fit):
            self.marker_fit += c.reseed.smoothing * (fit - self.marker_fit)
        p_inject = self.augmented.injection_probability(w_avg)
        if c.augmented.enabled and c.use_challengers:
            self._challenge(beams, tempered, p_inject)
        self.pf.resample_uniform()
        if c.augmented.enabled and not c.use_challengers:
            self._inject(p_inject)
        if math.isfinite(fit):
            self._reseed(beams)
        self._estimate = self.estimate()
        return self._estimate

    def _challenge(self, beams, tracked, probability):
        """Recovery through the challenger filter: started (from this scan's best places among
        `global_candidates` uniform poses) when augmented MCL's trigger fires or while searching
        after a uniform start, weighted by the same scans, and handed the tracked set when it
        has won (onboard.laser.challengers)."""
        ch, c = self.challengers, self.cfg
        searching = self._searching and self.updates <= c.challengers.search_updates  # after a uniform start
        if not ch.active and (searching or self.rng.random() < probability):
            ch.start(self._candidates(beams, ch.pf.n))  # a search of the whole map, this scan's best places
            self.injected += ch.pf.n
        if not ch.active:
            return
        loglik = tempered_log_likelihood(ch.pf.pose, beams, self.grid, c.model)[0]
        if ch.update(loglik, tracked, len(beams)):
            self.pf.reset_to(ch.poses(self.pf.n, self.rng))
            self.recoveries += 1

    def _inject(self, probability):
        """Augmented MCL: replace a binomial(n, probability) draw of particles by
        random poses in free space."""
        k = int(self.rng.binomial(self.pf.n, min(probability, 1.0)))
        self.injected += self._replace_random(self._free_poses(k))

    def _reseed(self, beams):
        """Replace particles by poses drawn from the reflections, as many as the
        smoothed marker fit asks for (after resampling every particle weighs the same)."""
        k = reseed_count(self.marker_fit, self.pf.n, self.cfg.reseed)
        self.reseeded += self._replace_random(self._poses_from_reflections(k, beams))

    def _replace_random(self, poses):
        """Random particles become `poses` (3, k); after resampling every particle
        weighs the same, so random ones are as good as the least probable. Returns k."""
        k = poses.shape[1]
        if k:
            self.pf.pose[:, self.rng.choice(self.pf.n, size=k, replace=False)] = poses
        return k

    def _free_poses(self, k):
        """k poses uniform over the cells a robot can stand in, any heading."""
        g = self.grid
        cells = self.free[self.rng.integers(len(self.free), size=k)]
        return np.vstack([g.origin[0] + (cells[:, 1] + self.rng.random(k)) * g.resolution,
                          g.origin[1] + (cells[:, 0] + self.rng.random(k)) * g.resolution,
                          self.rng.uniform(-np.pi, np.pi, k)])

    def _poses_from_reflections(self, k, beams):
        """Up to k poses that each put one marker beam's endpoint (`beams`) on one marker;
        those where the robot could not stand are dropped. (3, <= k)."""
        m, g = self.cfg.model, self.grid
        angles, ranges = beams.angles[beams.marker], beams.ranges[beams.marker]
        if k == 0 or len(ranges) == 0 or len(g.markers) == 0:
            return np.zeros((3, 0))
        b = self.rng.integers(len(ranges), size=k)
        mk = g.markers[self.rng.integers(len(g.markers), size=k)]
        lx, ly, lth = m.laser_pose
        scanner_heading = self.rng.uniform(-np.pi, np.pi, k)
        sx = mk[:, 0] - ranges[b] * np.cos(scanner_heading + angles[b])
        sy = mk[:, 1] - ranges[b] * np.sin(scanner_heading + angles[b])
        theta = scanner_heading - lth
        x = sx - np.cos(theta) * lx + np.sin(theta) * ly  # the robot's origin, from the scanner's
        y = sy - np.sin(theta) * lx - np.cos(theta) * ly
        row, col, inside = g.cells(x, y)
        ok = inside & self.standable[row, col]
        return np.vstack([x[ok], y[ok], wrap_angle(theta[ok])])

    def estimate(self):
        return best_cluster_estimate(self.pf.pose, self.pf.p, self.pf.carpet, self.cfg.estimate, probabilities=False)
