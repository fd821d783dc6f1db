"""Vision-based Monte Carlo Localization: the paper's landmark MCL, one call per input.

Wires the particle machinery (`particle_filter`) to the landmark sensor model
(`landmark_model`), the landmark history (`landmark_history`), reseeding
(`reseeding`) and the distance correction (`distance_correction`).
Per camera frame (`landmarks`): correct distances (FA) -> history (HST) ->
sensor update + capped step (eqs. 4-6, DST) -> reseed -> resample (eq. 3) ->
estimate. Odometry (`odometry`) moves particles and history between frames.
"""

import math
from dataclasses import dataclass

import numpy as np

from onboard.landmarks.distance_correction import IDENTITY
from onboard.logs.records import LANDMARKS, is_landmark_id
from onboard.landmarks.landmark_history import LandmarkHistory
from onboard.landmarks.sensor_model import observation_likelihood
from onboard.filter.particle_filter import AugmentedMcl, ParticleFilter
from onboard.filter.particle_filter import reseed_count
from onboard.landmarks.reseeding import triangulate

MAX_DT = 1.0  # s: a larger gap between odometry records (clock jump) counts as this


@dataclass
class Observations:
    """One frame's usable observations as arrays (see `landmark_model`)."""

    index: np.ndarray  # (K,) landmark indices into field.landmarks
    bearing: np.ndarray  # (K,) rad, body frame
    distance: np.ndarray  # (K,) m, corrected when FA is on; NaN when unknown
    confidence: np.ndarray  # (K,) 0..1

    def __len__(self):
        return len(self.index)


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
        self._kinds = np.array([lm.kind for lm in field.landmarks])  # for the per-kind distance correction
        self.look_alikes = [field.look_alikes(i) for i in range(len(field.landmarks))]
        self.fit = 1.0  # smoothed per-observation likelihood of the particle set (the interface's fit)
        self.augmented = AugmentedMcl(cfg.augmented) if cfg.augmented.enabled else None
        self.last_odometry_t = None
        self.stats = LocalizerStats()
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

    def spread(self, sigma_xy, sigma_theta):
        """Widen the particle set (after a get-up turned the body); the landmark
        history, measured from the old pose, is dropped."""
        self.pf.spread(sigma_xy, sigma_theta)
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
            ranged = np.isfinite(obs.distance) & self.unique[obs.index]
            self.history.add(t, obs.index[ranged], obs.distance[ranged], obs.bearing[ranged], obs.confidence[ranged])
        if len(obs):
            likelihood, n_factors = self._likelihood(self.pf.pose, obs)
            self.pf.update(likelihood, self.cfg.capped_step)
            frame_fit = (float(likelihood.sum()) / len(likelihood)) ** (1.0 / max(n_factors, 1))
            a = self.cfg.reseed.smoothing
            self.fit = (1.0 - a) * self.fit + a * frame_fit
            self._reseed(obs)
            if self.augmented is not None:
                self._inject(obs, self.augmented.injection_probability(math.log(max(frame_fit, 1e-300))))
            self.pf.resample()
        return self.estimate()

    def sense(self, t, record):
        """A `landmarks` record (the interface's sensor update)."""
        return self.landmarks(t, record["observations"])

    def estimate(self):
        return self.pf.estimate(self.cfg.estimate)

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
        index, bearing, distance, confidence = [], [], [], []
        max_d = self.cfg.sensor.max_distance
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
            index.append(i)
            bearing.append(b)
            distance.append(d if _finite(d) and 0 < d <= max_d else np.nan)
            confidence.append(c)
        self.stats.observations += len(index)
        obs = Observations(
            np.array(index, dtype=np.intp), np.array(bearing, float), np.array(distance, float), np.array(confidence, float)
        )
        if self._corrects_distances and len(obs):
            ranged = np.isfinite(obs.distance)
            corrected, in_range = self.calibration.correct(np.where(ranged, obs.distance, 1.0),
                                                           self._kinds[obs.index])  # each kind its polynomial
            # a correction extrapolated far below its range can reach zero: no distance then
            obs.distance = np.where(ranged & (corrected > 0), corrected, np.nan)
            outside = ranged & ~in_range
            obs.confidence = np.where(outside, obs.confidence * self.cfg.sensor.out_of_range_confidence, obs.confidence)
        return obs

    @property
    def _corrects_distances(self):
        """FA on and a calibration to apply (eq. 11)."""
        return self.cfg.distance_correction and not self.calibration.is_identity

    def _likelihood(self, pose, obs):
        """Eq. 5 for poses (3, n) against one frame's observations."""
        if self.unique[obs.index].all():
            cand_index, cand_obs = obs.index, np.arange(len(obs))
        else:
            groups = [self.look_alikes[i] for i in obs.index]
            cand_index = np.concatenate(groups)
            cand_obs = np.repeat(np.arange(len(obs)), [len(g) for g in groups])
        return observation_likelihood(
            pose,
            self.field.xy,
            cand_index,
            cand_obs,
            (obs.bearing, obs.distance, obs.confidence),
            self.cfg.sensor,
            self.cfg.distance_updates,
        )

    def _reseed(self, obs):
        """Replace the least probable particles by triangulated poses, as many as
        the smoothed fit says (sensor resetting)."""
        n = reseed_count(self.fit, self.pf.n, self.cfg.reseed)
        if n == 0:
            return
        index, bearing, distance = self._reseed_inputs(obs)
        if len(index) == 0:
            return
        if self.cfg.reseed.distances == "corrected" and not self._corrects_distances:
            distance = np.full(len(index), np.nan)  # raw distances: triangulate from bearings alone
        poses = triangulate(self.field.xy[index], bearing, distance, n, self.rng, self.cfg.reseed)
        poses = poses[:, self.pf.on_carpet(poses)]
        if poses.shape[1] == 0:
            return
        likelihood, _ = self._likelihood(poses, obs)
        self.pf.replace_least_probable(poses, likelihood, self.cfg.capped_step)
        self.stats.reseeded += poses.shape[1]

    def _inject(self, obs, probability):
        """Augmented MCL: a binomial(n, probability) draw of the least probable particles
        become random poses on the carpet, through the capped step like reseeded ones."""
        k = int(self.rng.binomial(self.pf.n, min(probability, 1.0)))
        if k == 0:
            return
        poses = self.pf.uniform_poses(k)
        likelihood, _ = self._likelihood(poses, obs)
        self.pf.replace_least_probable(poses, likelihood, self.cfg.capped_step)
        self.stats.injected += k

    def _reseed_inputs(self, obs):
        """Unique landmarks to triangulate from: this frame's, or with HST the merged
        history (eq. 9) plus this frame's bearing-only sightings of other landmarks."""
        keep = self.unique[obs.index]
        index, bearing, distance = obs.index[keep], obs.bearing[keep], obs.distance[keep]
        if self.history is None or len(self.history) == 0:
            return _first_per_landmark(index, bearing, distance)
        h_index, h_d, h_o, _ = self.history.merged()
        extra = ~np.isin(index, h_index)
        return (
            np.concatenate([h_index, index[extra]]),
            np.concatenate([h_o, bearing[extra]]),
            np.concatenate([h_d, distance[extra]]),
        )


def _first_per_landmark(index, bearing, distance):
    """One observation per landmark (a frame may report a landmark twice)."""
    _, first = np.unique(index, return_index=True)
    return index[first], bearing[first], distance[first]


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
