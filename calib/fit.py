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
    The valid range is the measured range of the samples kept.
    Returns (DistanceCorrection, kept): kept marks the samples the fit used."""
    x = np.asarray(measured, dtype=float)
    y = np.asarray(actual, dtype=float)
    kept = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    need = max(min_samples, degree + 2)
    if kept.sum() < need:
        raise CalibrationError(f"too few samples to fit degree {degree}: {int(kept.sum())} (need {need})")
    poly = np.polynomial.Polynomial.fit(x[kept], y[kept], degree)
    r = np.where(kept, y - poly(np.where(kept, x, 0.0)), np.inf)
    med = np.median(r[kept])
    mad = 1.4826 * np.median(np.abs(r[kept] - med))
    if mad > 0:
        kept &= np.abs(r - med) <= reject_sigma * mad
        poly = np.polynomial.Polynomial.fit(x[kept], y[kept], degree)
    coeffs = poly.convert().coef
    coeffs = np.pad(coeffs, (0, max(0, degree + 1 - len(coeffs))))
    cal = DistanceCorrection(tuple(float(c) for c in coeffs), (float(x[kept].min()), float(x[kept].max())))
    return cal, kept


def error_statistics(predicted, actual):
    """RMS and maximum absolute error (m), maximum relative error (fraction)."""
    err = np.asarray(predicted, float) - np.asarray(actual, float)
    rel = np.abs(err) / np.asarray(actual, float)
    return {"rms": float(np.sqrt(np.mean(err**2))), "max_abs": float(np.max(np.abs(err))),
            "max_rel": float(np.max(rel))}


def fit_statistics(cal, measured, actual):
    """Error statistics of the raw and the corrected distances (`before`, `after`)."""
    return error_statistics(measured, actual), error_statistics(cal.correct(measured)[0], actual)


def calibration_toml(cal, samples, before, after, provenance: dict) -> str:
    """The calibration file: [calibration] (what the runtime reads), [statistics]
    (`before` / `after` from fit_statistics over the `samples` the fit kept) and
    [provenance]."""
    lines = [cal.to_toml(), "[statistics]", f"samples = {samples}"]
    lines += [f"{k}_before = {v:.6f}" for k, v in before.items()]
    lines += [f"{k}_after = {v:.6f}" for k, v in after.items()]
    lines += ["", "[provenance]"]
    for k, v in provenance.items():
        lines.append(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"')
    return "\n".join(lines) + "\n"
