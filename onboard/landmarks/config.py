"""The landmark localizer's configuration ([filter] table): sensor model,
landmark history, reseeding, and the paper's three switches.

The paper's six experimental conditions are three switches
(`history`, `distance_updates`, `distance_correction`); `apply_condition`
sets them from a condition name.
"""

import dataclasses
import math
from dataclasses import dataclass, field

from onboard.errors import ConfigError
from onboard.filter.config import AugmentedMclConfig, CappedStep, EstimateConfig, KldConfig, MotionNoise
from onboard.tomlconf import check_nonneg, check_positive

RESEED_DISTANCES = ("always", "corrected")  # ReseedConfig.distances
RAW, METRIC = "raw", "metric"
DISTANCES = (RAW, METRIC)  # SensorModel.distances, and a log header's `distances`
CAPPED_STEP, IMPORTANCE = "capped-step", "importance"
WEIGHTINGS = (CAPPED_STEP, IMPORTANCE)  # FilterConfig.weighting
# condition name -> (history, distance_updates, distance_correction)
CONDITIONS = {
    "none": (False, False, False),
    "hst": (True, False, False),
    "dst": (False, True, False),
    "fa": (False, False, True),
    "dst+fa": (False, True, True),
    "all": (True, True, True),
}


@dataclass(frozen=True)
class SensorModel:
    """Landmark sensor model. `bearing_sharpness` is the 50 of eq. 4.
    The distance similarity (used when distance updates are on) is a relative
    error model: s_d = exp(-0.5 * (ln(d_meas / d_exp) / distance_sigma)^2),
    suited to similar-triangle distances whose error grows with range.
    `out_of_range_confidence` scales the confidence of an observation whose raw
    distance lies outside the calibration's valid range; a raw distance beyond
    `max_distance` m is implausible and treated as unknown.
    `outlier_rate`: the share of readings unrelated to the pose (a look-alike, a
    reflection); each similarity then levels off at the density of such a
    reading (sensor_model.outlier_floor) instead of falling to zero. 0 is the
    paper's model. `bearing_correlation_time` and `distance_correlation_time` (s):
    how long a reading's error persists (a camera's systematic error at one
    viewpoint, a repeated frame): consecutive readings of a landmark within it are
    not independent evidence, and each counts as `sensor_model.reading_counts`
    says; 0 takes every reading as independent (the paper's model).
    `distances`: "raw" (vision's similar-triangles distances,
    corrected by the calibration polynomial, eq. 11) or "metric" (already
    metric, e.g. a range sensor's: used as measured, distance updates on; a
    log's header key `distances` says which its records are)."""

    bearing_sharpness: float = 50.0
    distance_sigma: float = 0.10  # twice the paper's largest corrected error (5 %)
    out_of_range_confidence: float = 0.5
    max_distance: float = 15.0
    outlier_rate: float = 0.0
    bearing_correlation_time: float = 0.0  # s
    distance_correlation_time: float = 0.0  # s
    distances: str = "raw"

    def validate(self):
        check_positive(self, "bearing_sharpness", "distance_sigma", "max_distance")
        if not 0 <= self.out_of_range_confidence <= 1:
            raise ValueError("out_of_range_confidence must be in [0, 1]")
        check_nonneg(self, "bearing_correlation_time", "distance_correlation_time")
        if not 0 <= self.outlier_rate < 1:
            raise ValueError(f"outlier_rate must be in [0, 1), got {self.outlier_rate}")
        if self.distances not in DISTANCES:
            raise ValueError(f"distances must be one of {', '.join(DISTANCES)}, got '{self.distances}'")


@dataclass(frozen=True)
class HistoryConfig:
    """Landmark history, eq. 10: an observation is dropped when older than
    max_age s, or the robot walked more than max_travel m or turned more than
    max_turn rad since it was made. capacity bounds the stored observations."""

    max_age: float = 3.0
    max_travel: float = 0.15
    max_turn: float = math.radians(10.0)
    capacity: int = 48

    def validate(self):
        check_positive(self, "max_age", "max_travel", "max_turn", "capacity")


@dataclass(frozen=True)
class ReseedConfig:
    """Sensor resetting: the least probable particles replaced by poses
    triangulated from the landmarks seen, jittered by the measurement noise (the
    `bearing_sigma` / `distance_sigma` below, or the sensor model's where that is
    sharper). How many, as a share of the set, follows two smoothed measures
    (weight `smoothing` per frame), whichever asks for more:
    - the paper's fit (sensor resetting as Lenser and Veloso's): the particles'
      mean per-observation likelihood; below `fit_threshold` (0.8: the average
      particle explains each observation worse than a ~12 deg bearing error would
      under eq. 4) a share max_fraction * (1 - fit / fit_threshold). It assumes
      eq. 4's broad similarity, under which a pose at the truth scores ~1; a
      calibrated model scores a pose at the truth 1/sqrt(2) per observation on
      average, and the threshold would reseed all the time (`calib noise` sets it
      to 0, off);
    - the agreement: whether the set's best particle explains the frame within
      the sensor model's own noise (`frame_agreement`: its normalized squared
      residuals within the chi-square quantile `agreement`); below 1, a share
      max_fraction * (1 - agreement). It asks for nothing while the set explains
      what is seen, whatever the model's sharpness: reseeding only where the
      sightings and the set disagree.
    `min_fraction`: replaced in every frame with observations whatever the fit
    (the paper's "a few particles with low probability are replaced" each frame);
    0 by default: on the real range-bearing sightings of MRCLAM (pairs of
    landmarks close together, one frame in four with two) the candidates it
    injects while the set is right cost 4 cm of mean error (30.0 against 25.6
    cm), on the simulated figure-8 they gain 0.7 cm (docs/results/landmark-logs.md).
    While only the minimum applies, it is replaced every `min_every`-th frame
    with observations, min_every times as many at once: the same rate, fewer
    triangulations (each costs as much as a sensor update); 1 is every frame.
    `single_landmark`: with only one ranged landmark to go on, seed a circle of
    candidates around it, in the directions the particle set sees it from (our
    addition: the paper's reseeding needs two or three landmarks).
    `distances`: "always" triangulates with every distance; "corrected" only
    with distances the calibration corrected (FA on, a calibration loaded) or
    metric ones, and otherwise from bearings alone, as the paper did: only once
    corrected were its distances reliable enough "for both probability updates
    and reseeding"."""

    enabled: bool = True
    single_landmark: bool = True
    distances: str = "always"
    fit_threshold: float = 0.8
    min_fraction: float = 0.0
    min_every: int = 2
    max_fraction: float = 0.25
    smoothing: float = 0.3
    bearing_sigma: float = math.radians(4.0)
    distance_sigma: float = 0.10  # relative
    agreement: float = 0.99
    min_separation: float = math.radians(15.0)

    def validate(self):
        check_nonneg(self, "fit_threshold", "bearing_sigma", "distance_sigma", "min_separation")
        if not 0.5 <= self.agreement < 1:
            raise ValueError(f"agreement must be in [0.5, 1), got {self.agreement}")
        if not isinstance(self.min_every, int) or isinstance(self.min_every, bool) or not 1 <= self.min_every <= 1000:
            raise ValueError(f"min_every must be an integer in 1..1000, got {self.min_every!r}")
        if self.distances not in RESEED_DISTANCES:
            raise ValueError(f"distances must be one of {', '.join(RESEED_DISTANCES)}, got '{self.distances}'")
        for n in ("min_fraction", "max_fraction", "smoothing"):
            if not 0 <= getattr(self, n) <= 1:
                raise ValueError(f"{n} must be in [0, 1]")


@dataclass(frozen=True)
class FilterConfig:
    """Everything the localizer needs besides the field and the calibration.
    `weighting`: "capped-step", the paper's probability filter (eq. 6: each
    particle's probability moves towards its likelihood by at most +up / -down,
    then the set is resampled after every frame with observations), suited to
    eq. 4's broad similarity; or "importance", Bayesian weights (each frame's
    likelihood multiplies them), the set resampled when its effective size falls
    below `resample_ess` of it: what a calibrated sensor model needs, whose
    likelihood falls by orders of magnitude within a few sigma where the capped
    step would let a pose 3 sigma off keep 90 % of its probability per frame
    (`calib noise` chooses it). `odometry_lag` (s): the robot moves this long
    after its odometry says (a velocity command executed late): each increment
    is applied once an input at least that much later arrives (`calib noise`
    measures it; 0: at once)."""

    particles: int = 400
    weighting: str = CAPPED_STEP
    resample_ess: float = 0.5
    odometry_lag: float = 0.0  # s
    history: bool = True
    distance_updates: bool = True
    distance_correction: bool = True
    motion: MotionNoise = field(default_factory=MotionNoise)
    sensor: SensorModel = field(default_factory=SensorModel)
    capped_step: CappedStep = field(default_factory=CappedStep)
    landmark_history: HistoryConfig = field(default_factory=HistoryConfig)
    reseed: ReseedConfig = field(default_factory=ReseedConfig)
    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    kld: KldConfig = field(default_factory=KldConfig)
    augmented: AugmentedMclConfig = field(default_factory=AugmentedMclConfig)  # off: reseeding recovers

    def validate(self):
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {', '.join(WEIGHTINGS)}, got '{self.weighting}'")
        if not 0 <= self.odometry_lag <= 5:
            raise ValueError(f"odometry_lag must be in 0..5 s, got {self.odometry_lag}")
        if not 0 < self.resample_ess <= 1:
            raise ValueError(f"resample_ess must be in (0, 1], got {self.resample_ess}")
        if not 1 <= self.particles <= 1_000_000:
            raise ValueError(f"particles must be in 1..1000000, got {self.particles}")
        if self.kld.enabled and self.kld.min_particles > self.particles:
            raise ValueError(f"kld.min_particles ({self.kld.min_particles}) must be <= particles ({self.particles})")

    @property
    def condition(self) -> str:
        """The paper's condition name these switches correspond to, or 'custom'."""
        key = (self.history, self.distance_updates, self.distance_correction)
        return next((n for n, v in CONDITIONS.items() if v == key), "custom")


def apply_condition(cfg: FilterConfig, condition: str) -> FilterConfig:
    """Return `cfg` with the three switches set for one of the paper's conditions."""
    if condition not in CONDITIONS:
        raise ConfigError(f"unknown condition '{condition}' (known: {', '.join(CONDITIONS)})")
    h, d, c = CONDITIONS[condition]
    return dataclasses.replace(cfg, history=h, distance_updates=d, distance_correction=c)
