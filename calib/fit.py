"""Fit the distance-correction polynomial (eq. 11) to (measured, actual) pairs."""

import numpy as np

from onboard.distance_correction import DistanceCorrection
from onboard.errors import LeggedMclError


class CalibrationError(LeggedMclError):
    """The samples cannot give a trustworthy correction."""


def fit_polynomial(measured, actual, degree=3, min_samples=10, reject_sigma=3.0):
    """Least squares actual = a0 + a1 X + ... + a_degree X^degree (eq. 11), in metres,
    with one pass of outlier rejection (residuals beyond `reject_sigma` robust
    standard deviations, from the median absolute deviation) and a refit.
    The valid range is the measured range of the samples kept."""
    x = np.asarray(measured, dtype=float)
    y = np.asarray(actual, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    x, y = x[ok], y[ok]
    if len(x) < max(min_samples, degree + 2):
        raise CalibrationError(f"too few samples to fit degree {degree}: {len(x)} (need {max(min_samples, degree + 2)})")
    poly = np.polynomial.Polynomial.fit(x, y, degree)
    r = y - poly(x)
    mad = 1.4826 * np.median(np.abs(r - np.median(r)))
    if mad > 0:
        keep = np.abs(r - np.median(r)) <= reject_sigma * mad
        x, y = x[keep], y[keep]
        poly = np.polynomial.Polynomial.fit(x, y, degree)
    coeffs = poly.convert().coef
    coeffs = np.pad(coeffs, (0, max(0, degree + 1 - len(coeffs))))
    return DistanceCorrection(tuple(float(c) for c in coeffs), (float(x.min()), float(x.max())))
