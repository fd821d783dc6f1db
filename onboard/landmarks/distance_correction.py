"""The distance-correction polynomial (eq. 11), read from a calibration file.

actual = a0 + a1 X + a2 X^2 + a3 X^3 for a raw (measured) distance X in m,
inside the measured range the fit is valid for; outside it the correction
continues along the tangent at the nearer end (linear, never exploding) and
the observation is flagged so its confidence can be lowered.

File (TOML):
    [calibration]
    coefficients = [a0, a1, a2, a3]   # m; any degree up to 3 (shorter lists allowed)
    valid_range = [xmin, xmax]        # measured m
Other tables (statistics, provenance) are allowed and ignored here.
"""

from dataclasses import dataclass

import numpy as np

from onboard.errors import ConfigError
from onboard.tomlconf import check_number, read_toml


@dataclass(frozen=True)
class DistanceCorrection:
    coefficients: tuple = (0.0, 1.0)
    valid_range: tuple = (0.0, float("inf"))

    @property
    def is_identity(self) -> bool:
        return tuple(self.coefficients) in ((0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0, 0.0))

    def correct(self, measured):
        """Eq. 11 inside the valid range, its tangent line outside. Returns
        (corrected distances, in_range mask)."""
        x = np.asarray(measured, dtype=float)
        lo, hi = self.valid_range
        xc = np.minimum(np.maximum(x, lo), hi)
        value, slope = 0.0, 0.0
        for a in reversed(self.coefficients):  # Horner for the polynomial and its derivative
            slope = slope * xc + value
            value = value * xc + a
        return value + slope * (x - xc), (x >= lo) & (x <= hi)

    def to_toml(self) -> str:
        """The [calibration] table as TOML text."""
        coeffs = ", ".join(repr(float(c)) for c in self.coefficients)
        lo, hi = self.valid_range
        return f"[calibration]\ncoefficients = [{coeffs}]\nvalid_range = [{float(lo)!r}, {float(hi)!r}]\n"


IDENTITY = DistanceCorrection()


def calibration_from_dict(data: dict, where: str) -> DistanceCorrection:
    """Validate the [calibration] table of a calibration file."""
    cal = data.get("calibration")
    if not isinstance(cal, dict):
        raise ConfigError(f"{where}: missing table [calibration]")
    for key in cal:
        if key not in ("coefficients", "valid_range"):
            raise ConfigError(f"{where}: [calibration]: unknown key '{key}'")
    coeffs = cal.get("coefficients")
    if not isinstance(coeffs, list) or not 1 <= len(coeffs) <= 4:
        raise ConfigError(f"{where}: [calibration].coefficients must be an array of 1 to 4 numbers (a0..a3)")
    coeffs = tuple(check_number(c, f"{where}: [calibration].coefficients[{i}]") for i, c in enumerate(coeffs))
    rng = cal.get("valid_range")
    if not isinstance(rng, list) or len(rng) != 2:
        raise ConfigError(f"{where}: [calibration].valid_range must be [min, max] in metres")
    lo = check_number(rng[0], f"{where}: [calibration].valid_range[0]", nonnegative=True)
    hi = check_number(rng[1], f"{where}: [calibration].valid_range[1]", positive=True)
    if hi <= lo:
        raise ConfigError(f"{where}: [calibration].valid_range: max {hi} must exceed min {lo}")
    cal = DistanceCorrection(coeffs, (lo, hi))
    check_monotonic(cal, where)
    return cal


MONOTONIC_SAMPLES = 256  # points of the valid range where a correction must be positive and increasing


def check_monotonic(cal: DistanceCorrection, where: str):
    """A distance correction grows with the measured distance and stays positive over
    its valid range (beyond it, the tangent continues it); ConfigError otherwise: a
    decreasing one would turn a far landmark into a near one."""
    lo, hi = cal.valid_range
    x = np.linspace(lo, hi, MONOTONIC_SAMPLES)
    y, _ = cal.correct(x)
    falls = np.flatnonzero(np.diff(y) <= 0)
    if falls.size:
        a, b = x[falls[0]], x[min(falls[-1] + 1, x.size - 1)]
        raise ConfigError(f"{where}: [calibration]: the correction decreases between {a:.2f} and {b:.2f} m of its "
                          f"valid range (it must grow with the measured distance)")
    if y[x > 0].size and y[x > 0].min() <= 0:
        raise ConfigError(f"{where}: [calibration]: the correction is not positive at {x[x > 0][np.argmin(y[x > 0])]:.2f} m "
                          "of its valid range")


def load_calibration(path) -> DistanceCorrection:
    """Load a calibration file; None gives the identity."""
    if path is None:
        return IDENTITY
    return calibration_from_dict(read_toml(path), str(path))
