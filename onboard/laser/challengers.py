"""Recovery that has to prove itself: a challenger filter beside the tracked one.

Augmented MCL (Probabilistic Robotics, table 8.3) puts random poses straight into
the tracked set; on a real log one lucky scan can then hand a far look-alike
place the whole set, and the estimate jumps tens of metres (docs/results/laser-logs.md).
Here, when augmented MCL's trigger fires (w_fast falls below w_slow), random
poses go into a separate, smaller particle filter instead: it moves with the
same odometry, is weighted by the same scans and resampled on its own, so it
searches the map for a better explanation (it starts from the places that explain
the current scan best among `global_candidates` uniform poses; and for the first
`search_updates` updates after a uniform start a challenger always runs, since a
set that settled on a wrong place at the start gives augmented MCL no drop to
react to). It takes over the tracked set only
after it has explained `promote_updates` consecutive scans better than the
tracked set does, by `promote_margin` nats per beam on average (after
`burn_in` updates to gather), and gives up after `lifetime` updates.
"""

from dataclasses import dataclass

from onboard.filter.particle_filter import ParticleFilter, log_mean_exp


@dataclass(frozen=True)
class ChallengerConfig:
    particles: int = 2000  # the challenger filter's size
    burn_in: int = 2  # updates it gathers before it is compared
    promote_updates: int = 3  # consecutive better updates that hand it the tracked set
    promote_margin: float = 0.05  # nats per beam (log-likelihood of the scan / beams) it must win by
    lifetime: int = 15  # updates after which a challenger that has not won is dropped
    search_updates: int = 30  # after a uniform start, a challenger runs (restarted) for this many updates

    def validate(self):
        if self.particles < 1 or self.burn_in < 0 or self.promote_updates < 1 or self.lifetime < 1 \
                or self.search_updates < 0:
            raise ValueError("challengers: particles, promote_updates and lifetime must be >= 1, "
                             "burn_in and search_updates >= 0")
        if not self.promote_margin >= 0:
            raise ValueError("challengers.promote_margin must be >= 0")


class Challengers:
    """The challenger filter: `start(poses)`, `predict(...)` with every odometry input,
    `update(log_lik, tracked_log_lik, beams)` with every scan -> True when it wins."""

    def __init__(self, cfg: ChallengerConfig, rng, carpet):
        self.cfg = cfg
        self.pf = ParticleFilter(cfg.particles, rng, carpet, initial_probability=1.0 / cfg.particles)
        self.active = False
        self.age = self.wins = 0

    def start(self, poses):
        """The poses (3, particles) to search from (the caller's best places on this scan)."""
        self.pf.reset_to(poses)
        self.active, self.age, self.wins = True, 0, 0

    def predict(self, dx, dy, dtheta, dt, noise):
        if self.active:
            self.pf.predict(dx, dy, dtheta, dt, noise)

    def update(self, log_lik, tracked_log_lik, n_beams):
        """Weight and resample by this scan's log-likelihoods (tempered, as the tracked set's);
        True when the challengers have won (the caller hands them the tracked set)."""
        c = self.cfg
        self.age += 1
        if self.age > c.burn_in:
            margin = (log_mean_exp(log_lik) - log_mean_exp(tracked_log_lik)) / max(n_beams, 1)
            self.wins = self.wins + 1 if margin > c.promote_margin else 0
        self.pf.weight(log_lik)
        self.pf.resample_uniform()
        if self.wins >= c.promote_updates:
            self.active = False
            return True
        if self.age >= c.lifetime:
            self.active = False
        return False

    def poses(self, n, rng):
        """n poses drawn from the challengers (to become the tracked set)."""
        return self.pf.pose[:, rng.integers(self.pf.n, size=n)].copy()
