"""Fit the distance-correction polynomial (eq. 11) to (measured, actual) pairs."""

import numpy as np

from onboard.errors import ConfigError, LeggedMclError
from onboard.landmarks.distance_correction import DistanceCorrection
from onboard.landmarks.distance_correction import check_monotonic as load_time_checks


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
    kept &= inliers(r, kept, reject_sigma)
    poly = np.polynomial.Polynomial.fit(x[kept], y[kept], degree)
    coeffs = poly.convert().coef
    coeffs = np.pad(coeffs, (0, max(0, degree + 1 - len(coeffs))))
    cal = DistanceCorrection(tuple(float(c) for c in coeffs), (float(x[kept].min()), float(x[kept].max())))
    return cal, kept


def inliers(residuals, usable, reject_sigma=3.0):
    """The samples whose residual lies within `reject_sigma` robust standard deviations
    (1.4826 x the median absolute deviation) of the median residual: the one
    outlier rule `fit` and `check` share."""
    r = np.asarray(residuals, float)
    if not usable.any():
        return usable
    med = np.median(r[usable])
    mad = 1.4826 * np.median(np.abs(r[usable] - med))
    return usable & (np.abs(r - med) <= reject_sigma * mad) if mad > 0 else usable


MIN_SPAN = 1.0  # m: a measured range narrower than this cannot pin a cubic
MIN_RATIO = 2.0  # and its far end must be at least twice its near end


def check_range(measured):
    """Refuse samples whose measured range is too narrow to fit a correction over."""
    lo, hi = float(np.min(measured)), float(np.max(measured))
    if hi - lo < MIN_SPAN or hi < MIN_RATIO * lo:
        raise CalibrationError(f"measured range {lo:.2f}..{hi:.2f} m is too narrow: take samples spanning at least "
                               f"{MIN_SPAN:g} m and a factor {MIN_RATIO:g} (near to far)")


def check_monotonic(cal):
    """Refuse a correction that every loader would refuse (onboard's load-time check: not
    increasing or not positive over its valid range, a nonsense slope at an end)."""
    try:
        load_time_checks(cal, "the fitted correction")
    except ConfigError as e:
        raise CalibrationError(f"{e}; take more samples there, or fit a lower degree") from None


def choose_degree(measured, actual, degrees=(1, 2, 3), folds=5, seed=0):
    """Degree by k-fold cross-validation: the lowest whose held-out error is within
    2 % of the best (a simpler curve extrapolates more safely). The error is the
    robust RMS (1.4826 x median absolute held-out residual), so that a few
    misread samples do not hide a curvature the bulk of the samples shows."""
    x, y = np.asarray(measured, float), np.asarray(actual, float)
    order = np.random.default_rng(seed).permutation(x.size)
    fold = np.arange(x.size) % folds
    rms = {}
    for d in degrees:
        err = []
        for k in range(folds):
            test, train = order[fold == k], order[fold != k]
            cal, _ = fit_polynomial(x[train], y[train], degree=d)
            err.append(cal.correct(x[test])[0] - y[test])
        rms[d] = float(1.4826 * np.median(np.abs(np.concatenate(err))))
    best = min(rms.values())
    return next(d for d in degrees if rms[d] <= 1.02 * best), rms


def range_bins(measured, actual, cal=None, width=0.5):
    """Per actual-distance bin of `width` m: (lo, hi, n, median relative error, max relative error),
    of the raw distances, or of the corrected ones when `cal` is given."""
    x, y = np.asarray(measured, float), np.asarray(actual, float)
    est = cal.correct(x)[0] if cal is not None else x
    rel = (est - y) / y
    out = []
    for lo in np.arange(np.floor(y.min() / width) * width, y.max(), width):
        m = (y >= lo) & (y < lo + width)
        if m.any():
            out.append((float(lo), float(lo + width), int(m.sum()), float(np.median(rel[m])), float(np.max(np.abs(rel[m])))))
    return out


def error_statistics(predicted, actual):
    """RMS and maximum absolute error (m), maximum relative error (fraction)."""
    err = np.asarray(predicted, float) - np.asarray(actual, float)
    rel = np.abs(err) / np.asarray(actual, float)
    return {"rms": float(np.sqrt(np.mean(err**2))), "max_abs": float(np.max(np.abs(err))),
            "max_rel": float(np.max(rel))}


def fit_statistics(cal, measured, actual):
    """Error statistics of the raw and the corrected distances (`before`, `after`)."""
    return error_statistics(measured, actual), error_statistics(cal.correct(measured)[0], actual)


def calibration_tables(cal, statistics: dict, provenance: dict) -> dict:
    """The calibration file's distance part: [calibration] (what the runtime reads: the
    shared polynomial and one table per kind), [statistics] (per polynomial: samples kept,
    `before` / `after` from fit_statistics) and [provenance]."""
    return {"calibration": cal.to_dict(), "statistics": statistics, "provenance": provenance}


MIN_KIND_SAMPLES = 20  # a landmark kind with fewer samples takes the shared polynomial


def fit_group(measured, actual, degree):
    """One polynomial: (DistanceCorrection, kept mask, degree used, cross-validation RMS or None).
    `degree` 1..3 or "auto"; CalibrationError when the samples cannot give one."""
    if measured.size < 10:
        raise CalibrationError(f"too few samples ({measured.size}; need at least 10)")
    check_range(measured)
    if degree != "auto":
        cal, kept = fit_polynomial(measured, actual, degree=int(degree))
        check_monotonic(cal)
        return cal, kept, int(degree), None
    chosen, rms = choose_degree(measured, actual)
    refused = None
    for d in range(chosen, 0, -1):  # the chosen degree, else the next lower one the load-time checks accept
        cal, kept = fit_polynomial(measured, actual, degree=d)
        try:
            check_monotonic(cal)
        except CalibrationError as e:
            refused = refused or e
            continue
        return cal, kept, d, rms
    raise refused


def fit_by_kind(measured, actual, kinds, degree="3", min_samples=MIN_KIND_SAMPLES):
    """A polynomial shared by all samples, and one per landmark kind with at least
    `min_samples` samples that can be fitted. Returns (DistanceCorrection, fits, skipped):
    fits {name: (cal, kept, degree, rms)} ("shared" and each kind), skipped {kind: why}."""
    fits = {"shared": fit_group(measured, actual, degree)}
    skipped = {}
    for kind in sorted(set(kinds.tolist())):
        mine = kinds == kind
        if mine.sum() < min_samples:
            skipped[kind] = f"{int(mine.sum())} samples (a kind needs {min_samples})"
            continue
        try:
            fits[kind] = fit_group(measured[mine], actual[mine], degree)
        except CalibrationError as e:
            skipped[kind] = str(e)
    shared = fits["shared"][0]
    own = tuple((k, f[0]) for k, f in fits.items() if k != "shared")
    return DistanceCorrection(shared.coefficients, shared.valid_range, own), fits, skipped


def judge(cal, measured, actual, kinds, tolerance_percent, min_band=5):
    """Whether `cal` holds on samples: per polynomial (each kind with its own, then
    "shared" for the rest), the samples inside its valid range, outliers left out by
    the rule `fit` uses (`inliers`), and each 0.5 m band of actual distance with at
    least `min_band` samples; it holds when no band's median error passes the tolerance.
    Returns (holds, rows, worst %): rows (name, polynomial, its samples, inside, kept, bands) as masks over the samples."""
    own = [k for k, _ in cal.kinds]
    groups = [(k, kinds == k) for k in own] + [("shared", ~np.isin(kinds, own))]
    rows, worst, judged = [], 0.0, 0
    for name, mine in groups:
        if not mine.any() or (name == "shared" and not cal.has_shared):
            continue
        poly = cal.for_kind(name)
        lo, hi = poly.valid_range
        inside = mine & (measured >= lo) & (measured <= hi)
        kept = inliers(poly.correct(measured)[0] - actual, inside)
        bands = range_bins(measured[kept], actual[kept], poly) if kept.any() else []
        judged_bands = [b for b in bands if b[2] >= min_band]
        judged += len(judged_bands)
        worst = max([worst] + [abs(b[3]) for b in judged_bands])
        rows.append((name, poly, mine, inside, kept, bands))
    return judged > 0 and 100 * worst <= tolerance_percent, rows, 100 * worst
