"""Vision-based Monte Carlo Localization: the paper's landmark MCL, one call per input.

Wires the particle machinery (`particle_filter`) to the landmark sensor model
(`sensor_model`), the landmark history (`landmark_history`), reseeding
(`reseeding`) and the distance correction (`distance_correction`).
Per camera frame (`landmarks`): correct distances (FA) -> history (HST) ->
sensor update + capped step (eqs. 4-6, DST) -> reseed -> resample (eq. 3) ->
estimate. Odometry (`odometry`) moves particles and history between frames.
"""

import math
from dataclasses import dataclass

import numpy as np

from onboard.filter.estimate import carried_estimate
from onboard.landmarks.distance_correction import IDENTITY
from onboard.logs.records import LANDMARKS, is_landmark_id
from onboard.landmarks.landmark_history import LandmarkHistory
from onboard.landmarks.sensor_model import observation_rows, rows_likelihood
from onboard.filter.particle_filter import AugmentedMcl, ParticleFilter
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
        self.fit = 1.0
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
        if self.cfg.history and self.history is None:
            self.history = LandmarkHistory(self.cfg.landmark_history, len(self.field.landmarks))
        elif not self.cfg.history:
            self.history = None

    def odometry(self, t, dx, dy, dtheta):
        """Robot-frame displacement (m, m, rad) since the previous odometry input, at time t (s)."""
        dt = 0.0 if self.last_odometry_t is None else min(max(t - self.last_odometry_t, 0.0), MAX_DT)
        self.last_odometry_t = t
        self.stats.odometry += 1
        self.pf.predict(dx, dy, dtheta, dt, self.cfg.motion)
        if self._estimate is not None:
            self._estimate = carried_estimate(self._estimate, dx, dy, dtheta, self.field.carpet)
        if self.history is not None:
            self.history.move(dx, dy, dtheta)

    def landmarks(self, t, observations):
        """One camera frame's observations: dicts with `landmark` (id), `bearing`
        (rad), `distance` (raw m or None), `confidence` (0..1). Unknown ids and
        non-finite values are counted and skipped. Returns the estimate."""
        self.stats.frames += 1
        obs = self._arrays(observations)
        if self.history is not None:
            self.history.expire(t)
            if len(obs):
                ranged = np.isfinite(obs.distance) & self.unique[obs.index]
                self.history.add(t, obs.index[ranged], obs.distance[ranged], obs.bearing[ranged], obs.confidence[ranged])
        if len(obs):
            self._estimate = None  # the set changes: computed afresh (also when a step below fails)
            rows = self._rows(obs)
            likelihood = rows_likelihood(self.pf.pose, rows)
            self.pf.update(likelihood, self.cfg.capped_step)
            frame_fit = (float(likelihood.sum()) / len(likelihood)) ** (1.0 / max(rows.n_factors, 1))
            a = self.cfg.reseed.smoothing
            self.fit = (1.0 - a) * self.fit + a * frame_fit
            self._reseed(obs, rows)
            if self.augmented is not None:
                self._inject(rows, self.augmented.injection_probability(math.log(max(frame_fit, 1e-300))))
            self.pf.resample()
        return self.estimate()

    def sense(self, t, record):
        """A `landmarks` record (the interface's sensor update)."""
        return self.landmarks(t, record["observations"])

    def estimate(self):
        """The best-cluster estimate of the particle set (onboard.filter.estimate), computed
        after each frame with observations (or a reset) changed the set; between them,
        when only motion updates moved it, that estimate carried by the odometry
        (`carried_estimate`), as AMCL publishes its last update's pose through odom."""
        if self._estimate is None:
            self._estimate = self.pf.estimate(self.cfg.estimate)
        return self._estimate

    @property
    def bounds(self):
        """Where the robot can be (xmin, xmax, ymin, ymax), m: the carpet."""
        return self.field.carpet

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
        """FA on and a calibration to apply (eq. 11)."""
        return self.cfg.distance_correction and not self.calibration.is_identity

    def _rows(self, obs):
        """One frame's observations as sensor-model rows (eq. 5's factors): a row per
        observation of a unique landmark, one per look-alike of a non-unique one."""
        if self._all_unique or self.unique[obs.index].all():
            cand_index, cand_obs = obs.index, np.arange(len(obs))
        else:
            groups = [self.look_alikes[i] for i in obs.index]
            cand_index = np.concatenate(groups)
            cand_obs = np.repeat(np.arange(len(obs)), [len(g) for g in groups])
        return observation_rows(self.field.xy, cand_index, cand_obs, (obs.bearing, obs.distance, obs.confidence),
                                self.cfg.sensor, self.cfg.distance_updates)

    def _reseed(self, obs, rows):
        """Replace the least probable particles by triangulated poses, as many as
        the smoothed fit says (sensor resetting); while only the minimum applies,
        every cfg.reseed.min_every-th frame, that many times the minimum."""
        cfg = self.cfg.reseed
        fraction = reseed_fraction(self.fit, cfg)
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
        if cfg.distances == "corrected" and not self._corrects_distances:
            distance = np.full(len(index), np.nan)  # raw distances: triangulate from bearings alone
        poses = triangulate(self.field.xy[index], bearing, distance, n, self.rng, cfg)
        poses = poses[:, self.pf.on_carpet(poses)]
        if poses.shape[1] == 0:
            return
        self.pf.replace_least_probable(poses, rows_likelihood(poses, rows), self.cfg.capped_step)
        self.stats.reseeded += poses.shape[1]

    def _inject(self, rows, probability):
        """Augmented MCL: a binomial(n, probability) draw of the least probable particles
        become random poses on the carpet, through the capped step like reseeded ones."""
        k = int(self.rng.binomial(self.pf.n, min(probability, 1.0)))
        if k == 0:
            return
        poses = self.pf.uniform_poses(k)
        self.pf.replace_least_probable(poses, rows_likelihood(poses, rows), self.cfg.capped_step)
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
