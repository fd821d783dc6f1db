"""The particle filter's configuration: odometry noise of the motion model,
the capped step (eq. 6), the estimate, KLD-sampling and augmented MCL;
shared by the landmark and the laser localizers."""

import dataclasses
import math
from dataclasses import dataclass

from onboard.tomlconf import check_nonneg, check_positive


@dataclass(frozen=True)
class MotionNoise:
    """Odometry noise of the motion update (robot frame). Standard deviations:
    translation sigma = trans_per_trans * |d| + trans_per_rot * |dtheta|  (m),
    rotation sigma    = rot_per_rot * |dtheta| + rot_per_trans * |d|      (rad),
    plus a diffusion floor of trans_diffusion m/sqrt(s) and rot_diffusion
    rad/sqrt(s) so a standing robot's cloud does not collapse. The defaults cover
    a legged walk's ~10 % odometry scale error and slip."""

    trans_per_trans: float = 0.15
    trans_per_rot: float = 0.02  # m per rad turned
    rot_per_rot: float = 0.15
    rot_per_trans: float = 0.15  # rad per m walked
    trans_diffusion: float = 0.01  # m / sqrt(s)
    rot_diffusion: float = 0.02  # rad / sqrt(s)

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
