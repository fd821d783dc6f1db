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
    `max_distance` m is implausible and treated as unknown."""

    bearing_sharpness: float = 50.0
    distance_sigma: float = 0.10  # twice the paper's largest corrected error (5 %)
    out_of_range_confidence: float = 0.5
    max_distance: float = 15.0

    def validate(self):
        check_positive(self, "bearing_sharpness", "distance_sigma", "max_distance")
        if not 0 <= self.out_of_range_confidence <= 1:
            raise ValueError("out_of_range_confidence must be in [0, 1]")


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
    """Sensor resetting. `fit` = per-observation geometric-mean likelihood of
    the particles, smoothed over frames with weight `smoothing`. When it falls
    below `fit_threshold`, a fraction max_fraction * (1 - fit / fit_threshold)
    of the particles (the least probable) is replaced by poses triangulated
    from the landmarks seen, jittered by the measurement noise below; and in
    every frame at least `min_fraction` is (the paper's "a few particles with
    low probability are replaced" each frame: it keeps fresh hypotheses from
    the observations in the set even when a wrong cluster explains them well).
    While the fit is good enough that only the minimum applies, that minimum is
    replaced every `min_every`-th frame with observations, min_every times as
    many at once: the same rate, a quarter of the triangulations at the
    default (each costs as much as a sensor update, whatever its size); 1 is
    every frame.
    `single_landmark`: with only one ranged landmark to go on, seed a circle of
    candidates around it (our addition: the paper's reseeding needs two or
    three landmarks).
    `distances`: "always" triangulates with every distance; "corrected" only
    with distances the calibration corrected (FA on, a calibration loaded) and
    otherwise from bearings alone, as the paper did: only once corrected were
    its distances reliable enough "for both probability updates and
    reseeding"."""

    enabled: bool = True
    single_landmark: bool = True
    distances: str = "always"
    fit_threshold: float = 0.8
    min_fraction: float = 0.01
    min_every: int = 2
    max_fraction: float = 0.25
    smoothing: float = 0.3
    bearing_sigma: float = math.radians(4.0)
    distance_sigma: float = 0.10  # relative

    def validate(self):
        check_nonneg(self, "fit_threshold", "bearing_sigma", "distance_sigma")
        if not isinstance(self.min_every, int) or isinstance(self.min_every, bool) or not 1 <= self.min_every <= 1000:
            raise ValueError(f"min_every must be an integer in 1..1000, got {self.min_every!r}")
        if self.distances not in RESEED_DISTANCES:
            raise ValueError(f"distances must be one of {', '.join(RESEED_DISTANCES)}, got '{self.distances}'")
        for n in ("min_fraction", "max_fraction", "smoothing"):
            if not 0 <= getattr(self, n) <= 1:
                raise ValueError(f"{n} must be in [0, 1]")


@dataclass(frozen=True)
class FilterConfig:
    """Everything the localizer needs besides the field and the calibration."""

    particles: int = 400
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
