"""Vision-based Monte Carlo Localization: the paper's landmark MCL, one call per input.

Wires the particle machinery (`particle_filter`) to the landmark sensor model
(`sensor_model`), the landmark history (`landmark_history`), reseeding
(`reseeding`) and the distance correction (`distance_correction`).
Per camera frame (`landmarks`): correct distances (FA) -> history (HST) ->
sensor update + capped step (eqs. 4-6, DST) -> reseed -> resample (eq. 3) ->
estimate. Odometry (`odometry`) moves particles and history between frames.
"""

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from onboard.filter.estimate import Estimate, carried_estimate
from onboard.filter.motion_model import motion_sigmas
from onboard.landmarks.distance_correction import IDENTITY
from onboard.logs.records import LANDMARKS, is_finite_number, is_landmark_id
from onboard.landmarks.landmark_history import LandmarkHistory
from onboard.landmarks.config import IMPORTANCE, METRIC, RAW
from onboard.landmarks.sensor_model import (bearing_sigma, observation_rows, reading_counts, rows_likelihood,
                                            rows_log_likelihood, rows_terms, weighted_terms)
from onboard.filter.particle_filter import AugmentedMcl, ParticleFilter, chi2_quantile, normal_quantile
from onboard.filter.particle_filter import reseed_fraction
from onboard.landmarks.reseeding import triangulate

MAX_DT = 1.0  # s: a larger gap between odometry records (clock jump) counts as this


@dataclass
class Observations:
    """One frame's usable observations as arrays (see `sensor_model`)."""

    index: np.ndarray  # (K,) landmark indices into field.landmarks
    bearing: np.ndarray  # (K,) rad, body frame
    distance: np.ndarray  # (K,) m, corrected when FA is on; NaN when unknown
    confidence: np.ndarray  # (K,) 0..1

    def __len__(self):
        return len(self.index)


NO_OBSERVATIONS = Observations(np.zeros(0, np.intp), np.zeros(0), np.zeros(0), np.zeros(0))  # an empty frame's


@dataclass
class LocalizerStats:
    frames: int = 0
    odometry: int = 0
    observations: int = 0
    rejected_observations: int = 0  # unknown landmark or unusable values
    reseeded: int = 0
    injected: int = 0  # augmented MCL's random poses
    unusable_distances: int = 0  # negative, non-finite or implausible: used as bearing-only


class Localizer:
    """The on-board localizer: `odometry(...)` and `landmarks(...)` as inputs arrive,
    `estimate()` any time. Deterministic for a given seed and input sequence.
    Implements onboard.filter.interface.Localizer (`sense` reads `landmarks` records)."""

    sensor = LANDMARKS

    def __init__(self, field, cfg, calibration=IDENTITY, seed=0):
        self.field = field
        self.cfg = cfg
        self.calibration = calibration
        self.rng = np.random.default_rng(seed)
        self.pf = ParticleFilter(cfg.particles, self.rng, field.carpet, kld=cfg.kld)
        self.history = LandmarkHistory(cfg.landmark_history, len(field.landmarks)) if cfg.history else None
        self.unique = np.array([lm.unique for lm in field.landmarks])
        self._all_unique = bool(self.unique.all())  # no look-alikes to expand, no observation to drop for reseeding
        self._kinds = [lm.kind for lm in field.landmarks]  # for the per-kind distance correction
        self.look_alikes = [field.look_alikes(i) for i in range(len(field.landmarks))]
        self.fit = 1.0  # smoothed per-observation likelihood of the particle set (the interface's fit)
        self.agreement = 1.0  # smoothed: 1 while the best particles explain the frames within the noise
        self._agreement_z = normal_quantile(cfg.reseed.agreement)
        self._last_seen = np.full(len(field.landmarks), -np.inf)  # s: each landmark's latest sighting
        self._jitter = reseed_jitter(cfg)
        self._pending = deque()  # (t + odometry_lag, dx, dy, dtheta): odometry whose motion has not happened yet
        self.augmented = AugmentedMcl(cfg.augmented) if cfg.augmented.enabled else None
        self.last_odometry_t = None
        self.stats = LocalizerStats()
        self._quiet_frames = 0  # frames since the last minimum-only reseeding (ReseedConfig.min_every)
        self._estimate = None  # the estimate since the set last changed but by motion (see `estimate`)
        self.pf.reset_uniform()

    # -- inputs ---------------------------------------------------------------
    def reset(self, pose=None, sigma_xy=0.1, sigma_theta=0.1):
        """Forget everything: uniform prior, or a Gaussian around `pose` (x, y, theta)."""
        if pose is None:
            self.pf.reset_uniform()
        else:
            self.pf.reset_gaussian(*pose, sigma_xy, sigma_theta)
        if self.history is not None:
            self.history.clear()
        self.fit = self.agreement = 1.0
        self._last_seen[:] = -np.inf
        self._estimate = None

    def spread(self, sigma_xy, sigma_theta):
        """Widen the particle set (after a get-up turned the body); the landmark
        history, measured from the old pose, is dropped."""
        self.pf.spread(sigma_xy, sigma_theta)
        self._estimate = None
        if self.history is not None:
            self.history.clear()

    def set_condition(self, condition):
        """Switch to one of the paper's conditions (history, distance updates,
        distance correction) in place; ConfigError for an unknown name."""
        from onboard.landmarks.config import apply_condition

        self.cfg = apply_condition(self.cfg, condition)
        self._jitter = reseed_jitter(self.cfg)
        if self.cfg.history and self.history is None:
            self.history = LandmarkHistory(self.cfg.landmark_history, len(self.field.landmarks))
        elif not self.cfg.history:
            self.history = None

    def odometry(self, t, dx, dy, dtheta):
        """Robot-frame displacement (m, m, rad) since the previous odometry input, at time t (s).
        With cfg.odometry_lag, the motion it reports happens that much later: it is held until
        an input at least that much later comes (`_catch_up`)."""
        if self.cfg.odometry_lag > 0.0:
            self._pending.append((t + self.cfg.odometry_lag, dx, dy, dtheta))
            self._catch_up(t)
        else:
            self._move(t, dx, dy, dtheta)

    def _catch_up(self, t):
        """Apply the held odometry that has happened by time t (s)."""
        while self._pending and self._pending[0][0] <= t:
            self._move(*self._pending.popleft())

    def _move(self, t, dx, dy, dtheta):
        """The motion update by one increment, at time t (s)."""
        dt = 0.0 if self.last_odometry_t is None else min(max(t - self.last_odometry_t, 0.0), MAX_DT)
        self.last_odometry_t = t
        self.stats.odometry += 1
        self.pf.predict(dx, dy, dtheta, dt, self.cfg.motion)
        if self._estimate is not None:  # carried, its covariance grown by the motion's noise
            growth = (*motion_sigmas(dx, dy, dtheta, dt, self.cfg.motion), self.cfg.estimate.confidence_spread)
            self._estimate = carried_estimate(self._estimate, dx, dy, dtheta, self.field.carpet, growth)
        if self.history is not None:
            self.history.move(dx, dy, dtheta)

    def landmarks(self, t, observations):
        """One camera frame's observations: dicts with `landmark` (id), `bearing`
        (rad), `distance` (raw m or None), `confidence` (0..1). Unknown ids and
        non-finite values are counted and skipped. Returns the estimate."""
        self.stats.frames += 1
        if self._pending:
            self._catch_up(t)
        obs = self._arrays(observations)
        if self.history is not None:
            self.history.expire(t)
            if len(obs):
                ranged = np.isfinite(obs.distance) & self.unique[obs.index]
                self.history.add(t, obs.index[ranged], obs.distance[ranged], obs.bearing[ranged], obs.confidence[ranged])
        if len(obs):
            self._estimate = None  # the set changes: computed afresh (also when a step below fails)
            rows = self._rows(obs, self._reading_counts(t, obs))
            terms = rows_terms(self.pf.pose, rows)
            log_likelihood = weighted_terms(rows, terms, rows.weights)
            # the agreement takes each reading whole: is the set compatible with what was just seen
            whole = log_likelihood if rows.check_weights is rows.weights else \
                weighted_terms(rows, terms, rows.check_weights)
            n_factors = max(rows.n_factors, 1)
            a = self.cfg.reseed.smoothing
            self.agreement += a * (frame_agreement(float(whole.max()), n_factors, self._agreement_z) - self.agreement)
            log_evidence = self._weigh(log_likelihood)  # eq. 6, or importance weights
            frame_fit = math.exp(log_evidence / n_factors)
            self.fit += a * (frame_fit - self.fit)
            self._reseed(obs, rows)
            if self.augmented is not None:
                self._inject(rows, self.augmented.injection_probability(log_evidence / n_factors))
            self._resample()
        return self.estimate()

    def _weigh(self, log_likelihood):
        """The sensor update of the set by one frame's log-likelihoods (N,), which it may
        overwrite: the capped step (eq. 6) towards the likelihoods, or, with importance
        weighting, the weights times the likelihoods, normalized. Returns the log of the
        frame's mean likelihood over the set (capped step: each particle counted alike;
        importance: weighted, the evidence), the source of the fit."""
        if self.cfg.weighting == IMPORTANCE:
            return self.pf.weight(log_likelihood)
        likelihood = np.exp(log_likelihood, out=log_likelihood)
        self.pf.update(likelihood, self.cfg.capped_step)
        return math.log(max(float(likelihood.sum()) / len(likelihood), 1e-300))

    def _resample(self):
        """Eq. 3 after every frame with observations (the capped step); with importance
        weights only when the effective sample size has fallen below cfg.resample_ess of the set."""
        if self.cfg.weighting != IMPORTANCE:
            self.pf.resample()
        elif self.pf.effective_size() < self.cfg.resample_ess * self.pf.n:
            self.pf.resample_uniform()

    def _replace(self, poses, rows):
        """The least probable particles become `poses` (3, k) (reseeding, injection): through the
        capped step from the probability of the particle each replaces (eq. 6), or, with
        importance weights, the best of them at the set's average weight and the others in
        proportion to their likelihood. (They come from the observations, so their likelihood
        says which explains the frame best, not how probable they are: like the capped step's,
        they have to earn more weight over the frames that follow.)"""
        if self.cfg.weighting != IMPORTANCE:
            self.pf.replace_least_probable(poses, rows_likelihood(poses, rows), self.cfg.capped_step)
            return
        weights = rows_log_likelihood(poses, rows)
        weights -= weights.max()
        np.exp(weights, out=weights)
        self.pf.replace_lightest(poses, weights / self.pf.n)

    def sense(self, t, record):
        """A `landmarks` record (the interface's sensor update)."""
        return self.landmarks(t, record["observations"])

    def estimate(self):
        """The best-cluster estimate of the particle set (onboard.filter.estimate), computed
        after each frame with observations (or a reset) changed the set; between them,
        when only motion updates moved it, that estimate carried by the odometry
        (`carried_estimate`), as AMCL publishes its last update's pose through odom."""
        if self._estimate is None:
            self._estimate = self.pf.estimate(self.cfg.estimate, self.cfg.weighting != IMPORTANCE)
        return self._estimate

    @property
    def bounds(self):
        """Where the robot can be (xmin, xmax, ymin, ymax), m: the carpet."""
        return self.field.carpet

    def state(self) -> dict:
        """A snapshot a replay on other arithmetic re-synchronizes from (onboard.filter.interface)."""
        e = self._estimate
        return {**self.pf.state(), "fit": float(self.fit), "agreement": float(self.agreement),
                "quiet_frames": int(self._quiet_frames),
                "w": self.augmented.state() if self.augmented is not None else None,
                "estimate": None if e is None else [e.x, e.y, e.theta, e.confidence, e.weight,
                                                    *np.asarray(e.cov, float).ravel().tolist()]}

    def restore(self, state):
        """Take a `state()` snapshot; ValueError naming the field when it is not one (and
        then nothing is changed)."""
        scalars = [state.get(k) for k in ("fit", "agreement")]
        if not all(is_finite_number(v) for v in scalars):
            raise ValueError("'fit' and 'agreement' must be finite numbers")
        quiet = state.get("quiet_frames", 0)
        if not isinstance(quiet, int) or isinstance(quiet, bool) or quiet < 0:
            raise ValueError("'quiet_frames' must be a count")
        w, e = state.get("w"), state.get("estimate")
        AugmentedMcl.check(w)
        if e is not None and not (isinstance(e, list) and len(e) == 14 and all(is_finite_number(v) for v in e)):
            raise ValueError("'estimate' must be null or 14 finite numbers")
        self.pf.restore(state)  # checks its own fields before it changes anything
        self.fit, self.agreement = (float(v) for v in scalars)
        self._quiet_frames = quiet
        if self.augmented is not None:
            self.augmented.restore(w)
        # the estimate carried since the last frame (recomputed from the set when absent)
        self._estimate = None if e is None else Estimate(*e[:3], np.array(e[5:], float).reshape(3, 3), e[3], e[4])

    def counters(self):
        """Counters for the runtime's stats."""
        s = self.stats
        return {"observations": s.observations, "rejected_observations": s.rejected_observations,
                "reseeded": s.reseeded, "injected": s.injected, "unusable_distances": s.unusable_distances,
                "particles": self.pf.n}

    # -- internals ------------------------------------------------------------
    def _arrays(self, observations):
        """Validate one frame's observation dicts and correct their distances (FA), in
        plain Python over the few observations of a frame; then arrays."""
        if not observations:
            return NO_OBSERVATIONS
        index, bearing, distance, confidence = [], [], [], []
        max_d = self.cfg.sensor.max_distance
        correct = self.calibration.correct_one if self._corrects_distances else None
        for o in observations:
            lid = o.get("landmark") if isinstance(o, dict) else None
            i = self.field.index.get(lid) if is_landmark_id(lid) else None
            if i is None:
                self.stats.rejected_observations += 1
                continue
            b, d, c = o.get("bearing"), o.get("distance"), o.get("confidence", 1.0)
            # a bearing is an angle in (-pi, pi]: anything else is corrupted data, not a direction
            if not _finite(b) or abs(b) > math.pi + 1e-9 or not _finite(c) or not 0.0 <= c <= 1.0:
                self.stats.rejected_observations += 1
                continue
            if d is not None and not (_finite(d) and 0 < d <= max_d):
                self.stats.unusable_distances += 1  # kept as a bearing-only observation
            d = float(d) if _finite(d) and 0 < d <= max_d else math.nan
            if correct is not None and d == d:
                d, in_range = correct(d, self._kinds[i])  # eq. 11, each kind its polynomial
                if not in_range:
                    c = c * self.cfg.sensor.out_of_range_confidence
                if not d > 0:
                    d = math.nan  # a correction extrapolated far below its range can reach zero: no distance
            index.append(i)
            bearing.append(b)
            distance.append(d)
            confidence.append(c)
        self.stats.observations += len(index)
        return Observations(np.array(index, dtype=np.intp), np.array(bearing, float), np.array(distance, float),
                            np.array(confidence, float))

    @property
    def _corrects_distances(self):
        """FA on, raw distances, and a calibration to apply (eq. 11)."""
        return self.cfg.distance_correction and self.cfg.sensor.distances == RAW and not self.calibration.is_identity

    @property
    def _distances_trusted(self):
        """Distances good enough to triangulate from by the paper's rule (reseed.distances
        "corrected"): corrected by FA, or metric as measured."""
        return self._corrects_distances or self.cfg.sensor.distances == METRIC

    def _reading_counts(self, t, obs):
        """(bearing, distance) counts of this frame's readings (sensor_model.reading_counts), from the
        time since each landmark was last seen; None when every reading counts whole."""
        sensor = self.cfg.sensor
        if sensor.bearing_correlation_time <= 0.0 and sensor.distance_correlation_time <= 0.0:
            return None
        elapsed = t - self._last_seen[obs.index]  # inf for a first sighting
        self._last_seen[obs.index] = t
        return (reading_counts(elapsed, sensor.bearing_correlation_time),
                reading_counts(elapsed, sensor.distance_correlation_time))

    def _rows(self, obs, counts=None):
        """One frame's observations as sensor-model rows (eq. 5's factors): a row per
        observation of a unique landmark, one per look-alike of a non-unique one;
        `counts` as observation_rows takes them."""
        if self._all_unique or self.unique[obs.index].all():
            cand_index, cand_obs = obs.index, np.arange(len(obs))
        else:
            groups = [self.look_alikes[i] for i in obs.index]
            cand_index = np.concatenate(groups)
            cand_obs = np.repeat(np.arange(len(obs)), [len(g) for g in groups])
        return observation_rows(self.field.xy, cand_index, cand_obs, (obs.bearing, obs.distance, obs.confidence),
                                self.cfg.sensor, self.cfg.distance_updates, counts)

    def _reseed(self, obs, rows):
        """Replace the least probable particles by triangulated poses (sensor resetting), as many as
        the smoothed fit (the paper's rule) or the disagreement says, whichever asks for more
        (`reseed_fraction`); while only the minimum applies, every cfg.reseed.min_every-th frame,
        that many times the minimum."""
        cfg = self.cfg.reseed
        fraction = reseed_fraction(self.fit, cfg, self.agreement)
        if fraction <= cfg.min_fraction and cfg.min_every > 1:
            self._quiet_frames += 1
            if self._quiet_frames < cfg.min_every:
                return
            fraction *= self._quiet_frames
        self._quiet_frames = 0
        n = int(round(fraction * self.pf.n))
        if n == 0:
            return
        index, bearing, distance = self._reseed_inputs(obs)
        if len(index) == 0:
            return
        if cfg.distances == "corrected" and not self._distances_trusted:
            distance = np.full(len(index), np.nan)  # raw distances: triangulate from bearings alone
        poses = triangulate(self.field.xy[index], bearing, distance, n, self.rng, self._jitter, around=self.pf.pose[:2])
        poses = poses[:, self.pf.on_carpet(poses)]
        if poses.shape[1] == 0:
            return
        self._replace(poses, rows)
        self.stats.reseeded += poses.shape[1]

    def _inject(self, rows, probability):
        """Augmented MCL: a binomial(n, probability) draw of the least probable particles
        become random poses on the carpet, weighted like reseeded ones (`_replace`)."""
        k = int(self.rng.binomial(self.pf.n, min(probability, 1.0)))
        if k == 0:
            return
        self._replace(self.pf.uniform_poses(k), rows)
        self.stats.injected += k

    def _reseed_inputs(self, obs):
        """Unique landmarks to triangulate from: this frame's, or with HST the merged
        history (eq. 9) plus this frame's bearing-only sightings of other landmarks."""
        index, bearing, distance = obs.index, obs.bearing, obs.distance
        if not self._all_unique:
            keep = self.unique[index]
            index, bearing, distance = index[keep], bearing[keep], distance[keep]
        if self.history is None or not self.history.valid.any():
            return _first_per_landmark(index, bearing, distance)
        h_index, h_d, h_o, _ = self.history.merged()
        in_history = np.zeros(len(self.field.landmarks), bool)
        in_history[h_index] = True
        extra = ~in_history[index]
        return (
            np.concatenate([h_index, index[extra]]),
            np.concatenate([h_o, bearing[extra]]),
            np.concatenate([h_d, distance[extra]]),
        )


def reseed_jitter(cfg):
    """The reseed table with the measurement noise sampled into candidates: its own, or the
    sensor model's where that is sharper (a calibrated model says what the noise is)."""
    r, sensor = cfg.reseed, cfg.sensor
    return dataclasses.replace(r, bearing_sigma=min(r.bearing_sigma, bearing_sigma(sensor)),
                               distance_sigma=min(r.distance_sigma, sensor.distance_sigma))


def frame_agreement(best_log_likelihood, n_factors, z):
    """How well a frame's best particle explains it, in (0, 1]: 1 when its normalized squared
    residuals, -2 ln L (eq. 5's log with the model's own sigmas), are within the chi-square
    quantile of n_factors degrees of freedom at the normal quantile z (a pose at the truth
    scores that or better that often); beyond it, the per-factor likelihood of the best
    particle relative to that bound."""
    excess = -2.0 * best_log_likelihood - float(chi2_quantile(n_factors, z))
    return 1.0 if excess <= 0.0 else math.exp(-0.5 * excess / n_factors)


def _first_per_landmark(index, bearing, distance):
    """One observation per landmark (a frame may report a landmark twice)."""
    if len(index) == 1:
        return index, bearing, distance
    first = {}  # landmark -> its first observation (plain Python: np.unique imports numpy.ma, 1 MB resident)
    for k, i in enumerate(index.tolist()):
        first.setdefault(i, k)
    keep = [first[i] for i in sorted(first)]  # by landmark, as np.unique orders them
    return index[keep], bearing[keep], distance[keep]


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
