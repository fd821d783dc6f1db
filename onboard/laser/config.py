"""The laser localizer's configuration ([scan] table)."""

import math
from dataclasses import dataclass, field

from onboard.filter.config import AugmentedMclConfig, EstimateConfig, KldConfig, MotionNoise
from onboard.laser.challengers import ChallengerConfig
from onboard.laser.scan_model import ScanModelConfig
from onboard.tomlconf import check_nonneg


@dataclass(frozen=True)
class ReflectionReseed:
    """Sensor resetting from reflections: `fit` is `marker_fit` of the weighted set,
    smoothed with weight `smoothing` over the scans that have reflections; while it
    is below `fit_threshold`, a fraction max_fraction * (1 - fit / fit_threshold)
    of the particles (at least min_fraction) is replaced by poses drawn from the
    reflections (onboard.landmarks.reseeding.reseed_count)."""

    enabled: bool = True
    # a set near the truth scores > 0.6, one 1 m off < 0.1 (tests/test_corridor.py); one sighting of two ~0.5
    fit_threshold: float = 0.5
    min_fraction: float = 0.0
    max_fraction: float = 0.25
    smoothing: float = 0.5

    def validate(self):
        for name in ("fit_threshold", "min_fraction", "max_fraction", "smoothing"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"reseed.{name} must be in [0, 1]")


@dataclass(frozen=True)
class ScannerSpec:
    """The range scanner the robot carries ([scanner] table): what a simulated backend
    simulates (a real driver reports its own angles in each scan). Default: a SICK S300,
    270 degrees at 0.5 degree, 30 m."""

    angle_min: float = math.radians(-135.0)  # rad, scanner frame, CCW
    angle_increment: float = math.radians(0.5)  # rad
    beams: int = 541
    max_range: float = 30.0  # m

    def validate(self):
        if self.beams < 1 or not self.max_range > 0 or not self.angle_increment > 0:
            raise ValueError("beams must be >= 1, max_range and angle_increment > 0")
        if abs(self.angle_min) > 2 * math.pi or self.angle_increment * (self.beams - 1) > 2 * math.pi + 1e-9:
            raise ValueError("angle_min and beams x angle_increment must lie within one turn")


# A wheeled laser robot's odometry noise: about the spread per metre the earlier per-record model (0.15 of each
# increment, 0.01 m and 0.02 rad per sqrt(s)) gave at the shared CARMEN logs' record steps (ACES 3.6 cm, CSAIL 20 cm:
# 4.3e-3 and 7.3e-3 m^2, 1.1e-2 and 1.6e-2 rad^2 per metre), now whatever the record rate; 0.085 m and 0.12 rad per
# sqrt(m) (7.2e-3 m^2 and 1.4e-2 rad^2 per metre) keep CSAIL's errors inside the cloud's 95 % ellipsoid as often as
# before (docs/results/laser-logs.md: 0.07 and 0.1 gave 87.7-92.1 %).
LASER_MOTION = MotionNoise(trans_per_metre=0.085, trans_per_radian=0.01, trans_per_second=0.01, rot_per_radian=0.055,
                           rot_per_metre=0.12, rot_per_second=0.02)

GLOBAL_CANDIDATES = 200_000  # 20 per particle: on the shared logs the first fix at the first or second scan


@dataclass(frozen=True)
class ScanFilterConfig:
    """The laser localizer in a map (onboard.laser.scan_localizer; [scan] table)."""

    particles: int = 10000
    motion: MotionNoise = LASER_MOTION
    model: ScanModelConfig = field(default_factory=ScanModelConfig)
    augmented: AugmentedMclConfig = field(default_factory=lambda: AugmentedMclConfig(enabled=True))
    estimate: EstimateConfig = field(default_factory=lambda: EstimateConfig(cluster_cell=0.5))
    # AMCL's kld_err and kld_z when enabled; `particles` is then the maximum
    kld: KldConfig = field(default_factory=lambda: KldConfig(err=0.01))
    update_min_d: float = 0.2  # m: AMCL's; a scan updates the filter only after this much travel
    update_min_a: float = math.pi / 6  # rad: or this much turn (AMCL's)
    reseed: ReflectionReseed = field(default_factory=ReflectionReseed)
    clearance: float = 0.2  # m: the robot's radius; recovery poses go where it can stand
    # global localization, coarse to fine: the first scan after a uniform start scores this many
    # uniform poses and draws the particles from them (0 or <= particles: off)
    global_candidates: int = GLOBAL_CANDIDATES
    # ... then looks closer at the best: `global_refine_rounds` times, the `global_refine_top` best poses so
    # far each jittered `global_refine_copies` times (0.5 m and 0.2 rad, halved each round) and scored
    # too. A uniform grid of 200000 poses over a 59 x 59 m building is 0.3 m and 0.1 rad apart: the
    # candidate nearest the truth can score below one near a look-alike, and the draw, as sharp as the
    # likelihood, then takes the look-alike (ACES seed 5: 138 s to the first fix; refined, 0 s)
    global_refine_top: int = 500
    global_refine_copies: int = 20
    global_refine_rounds: int = 2
    # recovery: augmented MCL's random poses go to a challenger filter that must win over several
    # scans (onboard.laser.challengers); off: straight into the tracked set, as in AMCL
    challengers: ChallengerConfig = field(default_factory=ChallengerConfig)
    use_challengers: bool = True

    def validate(self):
        if self.particles < 1:
            raise ValueError("particles must be >= 1")
        if self.global_candidates < 0:
            raise ValueError("global_candidates must be >= 0")
        if min(self.global_refine_top, self.global_refine_copies, self.global_refine_rounds) < 0:
            raise ValueError("global_refine_top, global_refine_copies and global_refine_rounds must be >= 0")
        check_nonneg(self, "clearance")
        self.reseed.validate()
        self.challengers.validate()
        if self.update_min_d < 0 or self.update_min_a < 0:
            raise ValueError("update_min_d and update_min_a must be >= 0")
        self.model.validate()
