"""The distance-correction polynomial (eq. 11), read from a calibration file:
one per landmark kind, falling back to a shared one.

actual = a0 + a1 X + a2 X^2 + a3 X^3 for a raw (measured) distance X in m,
inside the measured range the fit is valid for; outside it the correction
continues along the tangent at the nearer end (linear, never exploding) and
the observation is flagged so its confidence can be lowered. Vision's bias
differs by landmark kind (a small beacon reads shorter than a wide goal), so a
file may give a polynomial per kind; an observation of a kind without one
takes the shared polynomial (none given: uncorrected, and flagged).

File (TOML):
    [calibration]                      # the shared polynomial (optional when kinds are given)
    coefficients = [a0, a1, a2, a3]    # m; any degree up to 3 (shorter lists allowed)
    valid_range = [xmin, xmax]         # measured m
    [calibration.beacon]               # any kind the field declares: the same two keys
    coefficients = [...]
    valid_range = [...]
Every polynomial must be positive and increasing over its valid range, with a
sane slope at its ends (the tangent it is extrapolated along). Other tables
(statistics, provenance, odometry) are allowed and ignored here.
"""

import functools
from dataclasses import dataclass

import numpy as np

from onboard.errors import ConfigError
from onboard.tomlconf import check_number, read_toml

POLYNOMIAL_KEYS = ("coefficients", "valid_range")
END_SLOPES = (0.25, 4.0)  # the tangent's slope at each end: flatter folds far landmarks together, steeper explodes


@dataclass(frozen=True)
class DistanceCorrection:
    coefficients: tuple = (0.0, 1.0)
    valid_range: tuple = (0.0, float("inf"))
    kinds: tuple = ()  # ((landmark kind, DistanceCorrection), ...): kinds with a polynomial of their own

    @property
    def is_identity(self) -> bool:
        return not self.kinds and tuple(self.coefficients) in ((0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0, 0.0))

    @property
    def has_shared(self) -> bool:
        """Whether a shared polynomial was given (not only per-kind ones)."""
        return tuple(self.coefficients) not in ((0.0, 1.0),) or self.valid_range != (0.0, float("inf"))

    def for_kind(self, kind) -> "DistanceCorrection":
        """The polynomial an observation of landmark kind `kind` is corrected with."""
        for k, cal in self.kinds:
            if k == kind:
                return cal
        return DistanceCorrection(self.coefficients, self.valid_range)

    def correct(self, measured, kinds=None):
        """Eq. 11 inside the valid range, its tangent line outside; `kinds` (an array of
        landmark kinds, one per distance) picks each one's polynomial. Returns
        (corrected distances, in_range mask)."""
        x = np.asarray(measured, dtype=float)
        value, in_range = self._polynomial(x)
        if kinds is not None and self.kinds:
            kinds = np.asarray(kinds)
            for kind, cal in self.kinds:
                mine = kinds == kind
                if mine.any():
                    v, r = cal._polynomial(x[mine])
                    value, in_range = value.copy(), in_range.copy()
                    value[mine], in_range[mine] = v, r
            if not self.has_shared:  # kinds without a polynomial: uncorrected, and flagged
                given = np.isin(kinds, [k for k, _ in self.kinds])
                value, in_range = np.where(given, value, x), in_range & given
        return value, in_range

    def correct_one(self, x: float, kind=None):
        """`correct` for one distance (a float) of landmark kind `kind`, in plain Python:
        a frame has a few observations, and numpy's per-call cost would be most of it.
        Returns (corrected distance, in range)."""
        cal = self._by_kind.get(kind) if kind is not None else None
        if cal is None:
            if kind is not None and self.kinds and not self.has_shared:
                return x, False  # a kind without a polynomial, and no shared one: uncorrected, and flagged
            cal = self
        lo, hi = cal.valid_range
        xc = min(max(x, lo), hi)
        value = slope = 0.0
        for a in reversed(cal.coefficients):  # Horner, as `_polynomial`
            slope = slope * xc + value
            value = value * xc + a
        return value + slope * (x - xc), lo <= x <= hi

    @functools.cached_property
    def _by_kind(self) -> dict:
        """{kind: its own DistanceCorrection} for the kinds that have one."""
        return dict(self.kinds)

    def _polynomial(self, x):
        lo, hi = self.valid_range
        xc = np.minimum(np.maximum(x, lo), hi)
        value, slope = 0.0, 0.0
        for a in reversed(self.coefficients):  # Horner for the polynomial and its derivative
            slope = slope * xc + value
            value = value * xc + a
        return np.asarray(value + slope * (x - xc), float) + np.zeros_like(x), (x >= lo) & (x <= hi)

    def to_dict(self) -> dict:
        """The [calibration] table (a log header carries it as it is)."""
        out = {}
        if self.has_shared or not self.kinds:
            out.update(coefficients=[float(c) for c in self.coefficients], valid_range=[float(v) for v in self.valid_range])
        for kind, cal in self.kinds:
            out[kind] = {"coefficients": [float(c) for c in cal.coefficients],
                         "valid_range": [float(v) for v in cal.valid_range]}
        return out

    def to_toml(self) -> str:
        """The [calibration] table (and one sub-table per kind) as TOML text."""
        from onboard.tomlconf import dumps

        return dumps({"calibration": self.to_dict()})


IDENTITY = DistanceCorrection()


def _polynomial_from_dict(table: dict, where: str) -> DistanceCorrection:
    coeffs = table.get("coefficients")
    if not isinstance(coeffs, list) or not 1 <= len(coeffs) <= 4:
        raise ConfigError(f"{where}.coefficients must be an array of 1 to 4 numbers (a0..a3)")
    coeffs = tuple(check_number(c, f"{where}.coefficients[{i}]") for i, c in enumerate(coeffs))
    rng = table.get("valid_range")
    if not isinstance(rng, list) or len(rng) != 2:
        raise ConfigError(f"{where}.valid_range must be [min, max] in metres")
    lo = check_number(rng[0], f"{where}.valid_range[0]", nonnegative=True)
    hi = check_number(rng[1], f"{where}.valid_range[1]", positive=True)
    if hi <= lo:
        raise ConfigError(f"{where}.valid_range: max {hi} must exceed min {lo}")
    cal = DistanceCorrection(coeffs, (lo, hi))
    check_monotonic(cal, where)
    return cal


def calibration_from_dict(data: dict, where: str) -> DistanceCorrection:
    """Validate the [calibration] table of a calibration file (its sub-tables: kinds)."""
    cal = data.get("calibration")
    if not isinstance(cal, dict):
        raise ConfigError(f"{where}: missing table [calibration]")
    kinds = []
    for key, value in cal.items():
        if isinstance(value, dict):
            kinds.append((key, _polynomial_from_dict(value, f"{where}: [calibration.{key}]")))
        elif key not in POLYNOMIAL_KEYS:
            raise ConfigError(f"{where}: [calibration]: unknown key '{key}' (coefficients, valid_range, or a table "
                              "per landmark kind)")
    if any(k in cal for k in POLYNOMIAL_KEYS) or not kinds:
        shared = _polynomial_from_dict(cal, f"{where}: [calibration]")
        return DistanceCorrection(shared.coefficients, shared.valid_range, tuple(kinds))
    return DistanceCorrection(kinds=tuple(kinds))


def load_calibration(path) -> DistanceCorrection:
    """Load a calibration file; None gives the identity."""
    if path is None:
        return IDENTITY
    return calibration_from_dict(read_toml(path), str(path))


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
        raise ConfigError(f"{where}: the correction decreases between {a:.2f} and {b:.2f} m of its "
                          f"valid range (it must grow with the measured distance)")
    if y[x > 0].size and y[x > 0].min() <= 0:
        raise ConfigError(f"{where}: the correction is not positive at {x[x > 0][np.argmin(y[x > 0])]:.2f} m "
                          "of its valid range")
    step = 1e-3 * (hi - lo)
    for end, a, b in (("near", lo, lo + step), ("far", hi - step, hi)):
        slope = float(np.diff(cal.correct(np.array([a, b]))[0])[0] / step)
        if not END_SLOPES[0] <= slope <= END_SLOPES[1]:
            raise ConfigError(f"{where}: the correction's slope at its {end} end is {slope:.2f} (outside "
                              f"{END_SLOPES[0]:g}..{END_SLOPES[1]:g}): extrapolated along it, distances beyond the "
                              "valid range would be nonsense")

