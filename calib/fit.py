"""Fit the distance-correction polynomial (eq. 11) to (measured, actual) pairs."""

import numpy as np

from onboard.errors import ConfigError, LeggedMclError
from onboard.landmarks.distance_correction import DistanceCorrection
from onboard.landmarks.distance_correction import check_monotonic as load_time_checks


class CalibrationError(LeggedMclError):
    """The samples cannot give a trustworthy correction."""


REJECTION_PASSES = 5  # of outlier rejection and refit, at most (it stops once the kept samples stay the same)
INVERSE_GRID = 200  # points of the measurement curve eq. 11's polynomial is fitted to


def fit_polynomial(measured, actual, degree=3, min_samples=10, reject_sigma=3.0):
    """Eq. 11's actual = a0 + a1 X + ... + a_degree X^degree (m), from samples whose
    noise is in the measured distance (the tape is exact). Least squares of actual on
    measured would flatten the curve (regression dilution: a far landmark read short
    would be corrected too little, and `check`'s bands of actual distance would show it).
    So the mean measurement curve, measured = g(actual), is fitted by least squares of
    relative residuals (the noise grows with the distance: weights 1 / actual), with
    outlier rejection (residuals beyond `reject_sigma` robust standard deviations, from
    the median absolute deviation) and a refit, repeated until the kept samples stay the same; eq. 11's polynomial is
    g's inverse, fitted (in relative terms) to g over the measured range.
    The valid range is the measured range of the samples kept.
    Returns (DistanceCorrection, kept): kept marks the samples the fit used."""
    from numpy.polynomial import Polynomial

    x = np.asarray(measured, dtype=float)
    y = np.asarray(actual, dtype=float)
    kept = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    need = max(min_samples, degree + 2)
    if kept.sum() < need:
        raise CalibrationError(f"too few samples to fit degree {degree}: {int(kept.sum())} (need {need})")
    usable = kept.copy()
    safe_y = np.where(usable, y, 1.0)
    for _ in range(REJECTION_PASSES):  # rejection from a fit the outliers pulled, then from cleaner ones
        g = Polynomial.fit(y[kept], x[kept], degree, w=1.0 / y[kept])
        now = inliers(np.where(usable, (x - g(safe_y)) / safe_y, np.inf), usable, reject_sigma)
        if now.sum() < need or np.array_equal(now, kept):
            break
        kept = now
    g = Polynomial.fit(y[kept], x[kept], degree, w=1.0 / y[kept])
    lo, hi = float(x[kept].min()), float(x[kept].max())
    true = np.linspace(y[kept].min(), y[kept].max(), INVERSE_GRID)  # where the samples support g
    coeffs = Polynomial.fit(g(true), true, degree, w=1.0 / true).convert().coef  # a g that folds: refused later
    coeffs = np.pad(coeffs, (0, max(0, degree + 1 - len(coeffs))))
    return DistanceCorrection(tuple(float(c) for c in coeffs), (lo, hi)), kept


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


DEGREE_SLACK = 0.005  # a lower degree is chosen while its held-out bias is within this (0.5 %) of the best


def choose_degree(measured, actual, degrees=(1, 2, 3), folds=5, seed=0):
    """Degree by k-fold cross-validation on what `check` judges: the held-out samples'
    median relative error in each 0.5 m band of actual distance (the correction's bias:
    the noise of single readings averages out of it, a missing curvature does not),
    as an RMS over the bands weighted by their samples. The lowest degree within
    DEGREE_SLACK of the best: a simpler curve extrapolates more safely.
    Returns (degree, {degree: held-out bias, a fraction})."""
    x, y = np.asarray(measured, float), np.asarray(actual, float)
    order = np.random.default_rng(seed).permutation(x.size)
    fold = np.arange(x.size) % folds
    bias = {}
    for d in degrees:
        rel = np.empty(x.size)
        for k in range(folds):
            test, train = order[fold == k], order[fold != k]
            cal, _ = fit_polynomial(x[train], y[train], degree=d)
            rel[test] = cal.correct(x[test])[0] / y[test] - 1.0
        bands = range_bins((1.0 + rel) * y, y)  # the held-out corrections' bands, as `check` bands them
        med, n = np.array([b[3] for b in bands]), np.array([b[2] for b in bands])
        bias[d] = float(np.sqrt(np.average(np.square(med), weights=n)))
    best = min(bias.values())
    return next(d for d in degrees if bias[d] <= best + DEGREE_SLACK), bias


BAND = 0.5  # m: the bands of actual distance `fit`, `check` and `collect` judge and cover


def range_bins(measured, actual, cal=None, width=BAND):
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


MIN_BAND = 5  # samples a judged band holds at least (its median is not one reading's luck)
MEDIAN_SE = 1.2533  # a median's standard error over the mean's, for normal errors (sqrt(pi / 2))
CONFIDENCE = 2.0  # standard errors beyond the tolerance a band's median must be to fail it (about 98 %, one-sided)


def pooled_bands(bands, min_band=MIN_BAND):
    """Which 0.5 m bands `check` judges together: a band with at least `min_band`
    samples alone; a run of neighbouring bands with fewer, pooled nearest first until a
    pool holds `min_band` (what is left at the run's far end joins the pool before it,
    or, in a run too thin for one pool, the nearer well-sampled band beside it).
    `bands` are range_bins rows (lo, hi, n, ...), in order; returns lists of their indices,
    none when all of them hold fewer than `min_band` samples together."""
    if sum(b[2] for b in bands) < min_band:
        return []
    groups, run = [], []  # run: the sparse bands not yet in a group
    for k, b in enumerate(bands):
        if b[2] >= min_band:
            if run:
                groups.append(run)
                run = []
            groups.append([k])
            continue
        run.append(k)
        if sum(bands[j][2] for j in run) >= min_band:
            groups.append(run)
            run = []
    if run:
        groups.append(run)
    enough = [sum(bands[j][2] for j in g) >= min_band for g in groups]
    out = []
    for g, ok in zip(groups, enough):  # a thin pool joins the pool or band before it (the one after, at the start)
        if ok or not out:
            out.append(list(g))
        else:
            out[-1] += g
    if len(out) > 1 and sum(bands[j][2] for j in out[0]) < min_band:
        out[1] = out[0] + out[1]
        out.pop(0)
    return out


def judge(cal, measured, actual, kinds, tolerance_percent, min_band=MIN_BAND):
    """Whether `cal` holds on samples: per polynomial (each kind with its own, then
    "shared" for the rest), the samples inside its valid range, outliers left out by
    the rule `fit` uses (`inliers`), in 0.5 m bands of actual distance; a band with
    fewer than `min_band` samples is judged pooled with its neighbours (`pooled_bands`).
    A band fails when its median error passes the tolerance by more than CONFIDENCE
    times the median's standard error (single readings are noisy: 10 samples of 8 %
    noise leave their median 3 % uncertain; averaged ones, as `collect` takes them,
    leave it a fraction of a percent); it holds when no judged band fails. A polynomial
    with fewer than `min_band` samples in all is not judged (said, not held against it).
    Returns (holds, rows, worst %): rows (name, polynomial, its samples, inside, kept,
    bands, judged) with masks over the samples; judged: (lo, hi, n, median error, band
    indices, standard error) per judged group. `holds` is False when nothing could be judged."""
    own = [k for k, _ in cal.kinds]
    groups = [(k, kinds == k) for k in own] + [("shared", ~np.isin(kinds, own))]
    rows, worst, judged_any, failed = [], 0.0, False, False
    for name, mine in groups:
        if not mine.any() or (name == "shared" and not cal.has_shared):
            continue
        poly = cal.for_kind(name)
        lo, hi = poly.valid_range
        inside = mine & (measured >= lo) & (measured <= hi)
        kept = inliers(poly.correct(measured)[0] - actual, inside)
        bands = range_bins(measured[kept], actual[kept], poly) if kept.any() else []
        rel = (poly.correct(measured[kept])[0] - actual[kept]) / actual[kept]
        judged = []
        for g in pooled_bands(bands, min_band):
            g_lo, g_hi = bands[g[0]][0], bands[g[-1]][1]
            e = rel[(actual[kept] >= g_lo) & (actual[kept] < g_hi)]
            med = float(np.median(e))
            se = MEDIAN_SE * 1.4826 * float(np.median(np.abs(e - med))) / np.sqrt(e.size)  # the median's own noise
            judged.append((g_lo, g_hi, int(e.size), med, g, se))
        judged_any |= bool(judged)
        worst = max([worst] + [abs(j[3]) for j in judged])
        failed |= any(abs(j[3]) - CONFIDENCE * j[5] > tolerance_percent / 100 for j in judged)
        rows.append((name, poly, mine, inside, kept, bands, judged))
    return judged_any and not failed, rows, 100 * worst
