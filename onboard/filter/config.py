"""The particle filter's configuration: odometry noise of the motion model,
the capped step (eq. 6), the estimate, KLD-sampling and augmented MCL;
shared by the landmark and the laser localizers."""

import dataclasses
import math
from dataclasses import dataclass

from onboard.tomlconf import check_nonneg, check_positive


@dataclass(frozen=True)
class MotionNoise:
    """Odometry noise of the motion update (robot frame), as noise densities: the
    variance of an increment grows linearly with the distance walked, the angle
    turned and the time taken, so that the same motion reported in 1, 2 or 10
    records gets the same spread (a random walk; eq. 1's noise):
    translation variance = trans_per_metre^2 |d| + trans_per_radian^2 |dtheta| + trans_per_second^2 dt  (m^2),
    rotation variance    = rot_per_radian^2 |dtheta| + rot_per_metre^2 |d| + rot_per_second^2 dt     (rad^2).
    Each coefficient is the standard deviation after one unit: m after 1 m walked,
    1 rad turned or 1 s (even standing: the cloud of a standing robot does not
    collapse), rad likewise. The defaults give the spread per second that the
    earlier per-record model (0.15 of each increment, 0.01 m and 0.02 rad per
    sqrt(s)) gave a walking ERS-7 at 30 Hz (0.3 m/s, 0.3 rad/s), and the same
    standing; `legged-mcl calib noise` fits them from logs with truth."""

    trans_per_metre: float = 0.03  # m per sqrt(m) walked
    trans_per_radian: float = 0.005  # m per sqrt(rad) turned
    trans_per_second: float = 0.01  # m per sqrt(s)
    rot_per_radian: float = 0.055  # rad per sqrt(rad) turned
    rot_per_metre: float = 0.02  # rad per sqrt(m) walked
    rot_per_second: float = 0.02  # rad per sqrt(s)

    def validate(self):
        check_nonneg(self, *(f.name for f in dataclasses.fields(self)))


@dataclass(frozen=True)
class CappedStep:
    """The probability filter of eq. 6: a particle's probability rises by at
    most `up` and falls by at most `down` per sensor update."""

    up: float = 0.1
    down: float = 0.05

    def validate(self):
        check_positive(self, "up", "down")


@dataclass(frozen=True)
class EstimateConfig:
    """Best-cluster estimate: particles are binned in cells of `cluster_cell` m;
    the 3x3 block of cells with the most probability is the best cluster.
    Confidence falls with the cluster's position spread on a scale of
    `confidence_spread` m."""

    cluster_cell: float = 0.4
    confidence_spread: float = 0.3

    def validate(self):
        check_positive(self, "cluster_cell", "confidence_spread")


@dataclass(frozen=True)
class KldConfig:
    """KLD-sampling (Fox 2003; AMCL's kld_err and kld_z): each resampling draws
    as many particles as needed for the set to stay, with the confidence `z`
    stands for, within `err` (KL divergence) of the distribution it resamples,
    counting the occupied histogram bins of bin_xy m x bin_xy m x bin_theta rad;
    between `min_particles` and the filter's `particles`. Off by default (the
    paper's filter keeps a fixed count). `z` is the upper standard normal
    quantile used directly in the bound, as AMCL uses kld_z."""

    enabled: bool = False
    min_particles: int = 100
    err: float = 0.02  # coarser than AMCL's 0.01: ~40 % fewer particles while tracking (docs/performance.md)
    z: float = 0.99  # AMCL's default kld_z
    bin_xy: float = 0.5  # m, AMCL's histogram cell
    bin_theta: float = math.radians(10.0)  # rad, AMCL's

    def validate(self):
        check_positive(self, "min_particles", "err", "z", "bin_xy", "bin_theta")


@dataclass(frozen=True)
class AugmentedMclConfig:
    """Augmented MCL's recovery (Thrun, Burgard and Fox, Probabilistic Robotics,
    table 8.3; AMCL's recovery_alpha_slow / _fast): w_slow and w_fast smooth the
    filter's per-measurement likelihood (log space) with weights alpha_slow and
    alpha_fast; each update, particles are replaced by random poses with
    probability max(0, 1 - w_fast / w_slow)."""

    enabled: bool = False
    alpha_slow: float = 0.001
    alpha_fast: float = 0.1

    def validate(self):
        if not (0 <= self.alpha_slow <= 1 and 0 <= self.alpha_fast <= 1):
            raise ValueError("alpha_slow and alpha_fast must be in [0, 1]")
