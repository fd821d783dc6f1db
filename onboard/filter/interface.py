"""The localizer interface: what the runtime's driver (onboard.runtime.driver)
needs of a localizer, whatever its sensor. The landmark localizer
(onboard.landmarks.localizer) and the laser localizer
(onboard.laser.scan_localizer) implement it; onboard.runtime.settings builds
either from a config or a log header."""

from typing import Protocol

from onboard.filter.estimate import Estimate
from onboard.filter.particle_filter import ParticleFilter


class Localizer(Protocol):
    sensor: str  # the record type its sensor update reads (onboard.logs.records): "landmarks" or "scan"
    pf: ParticleFilter  # the particle set, for telemetry and viewers

    @property
    def bounds(self) -> tuple:
        """Where the robot can be (xmin, xmax, ymin, ymax), m, field or map frame."""

    @property
    def fit(self) -> float | None:
        """How well the particles explain the recent sensor readings (smoothed,
        0..1), for the safety monitor's "moved without odometry" cue; None where
        the localizer has no such measure."""

    def odometry(self, t: float, dx: float, dy: float, dtheta: float) -> None:
        """Body-frame displacement (m, m, rad) since the previous odometry record, at time t (s)."""

    def sense(self, t: float, record: dict) -> Estimate:
        """One sensor record of type `sensor` (validated); returns the estimate after it."""

    def estimate(self) -> Estimate:
        """The current estimate."""

    def reset(self, pose=None) -> None:
        """Global localization (None), or a Gaussian around pose (x, y, theta)."""

    def spread(self, sigma_xy: float, sigma_theta: float) -> None:
        """Widen the particle set (m, rad)."""

    def set_condition(self, condition: str) -> None:
        """Switch to one of the paper's conditions; ConfigError where unknown or not applicable."""

    def counters(self) -> dict:
        """Counters for the runtime's stats (numbers only)."""

    def state(self) -> dict:
        """A snapshot of what the next cycles depend on (the particle set, its random
        generator, the smoothed fits), as a log record holds it: the robot records one
        every [runtime] particle_snapshots s, and a replay on other arithmetic takes it."""

    def restore(self, state: dict) -> None:
        """Take a `state()` snapshot (ValueError naming the field when it is not one)."""
