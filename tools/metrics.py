"""Error statistics of estimates against ground truth."""

import math
from dataclasses import dataclass

import numpy as np

from onboard.angles import wrap_angle


def paired_by_time(steps, truths):
    """`steps` each given the truth of its own time: the truth record at the step's time
    when the log has one (a runtime recording writes it after the estimate), else the
    latest before it. `truths`: (t, x, y, theta) in time order."""
    import bisect
    import dataclasses

    times = [t for t, *_ in truths]
    out = []
    for s in steps:
        k = bisect.bisect_right(times, s.t) - 1
        out.append(dataclasses.replace(s, truth=tuple(truths[k][1:])) if k >= 0 else s)
    return out


def pose_errors(steps):
    """Position (m) and absolute angle (rad) errors of ReplaySteps that have truth."""
    pairs = [(s.estimate, s.truth) for s in steps if s.truth is not None]
    if not pairs:
        return np.zeros(0), np.zeros(0)
    est = np.array([(e.x, e.y, e.theta) for e, _ in pairs])
    tru = np.array([t for _, t in pairs])
    pos = np.hypot(est[:, 0] - tru[:, 0], est[:, 1] - tru[:, 1])
    ang = np.abs(wrap_angle(est[:, 2] - tru[:, 2]))
    return pos, ang


CHI2_3DOF_95 = 7.815  # the 95 % quantile of chi-square with 3 degrees of freedom (x, y, theta)
COV_FLOOR = np.diag([1e-6, 1e-6, 1e-8])  # m^2, m^2, rad^2: 1 mm, 0.006 deg; a cloud resampled to one pose has none


def covered(errors, covs, quantile=CHI2_3DOF_95):
    """Share of errors (K, 3: x, y m, theta rad wrapped) inside their estimate's 95 %
    ellipsoid, covs (K, 3, 3): the normalized estimation error squared e^T P^-1 e
    (Bar-Shalom's NEES) at most the chi-square quantile. A filter whose confidence matches
    the evidence covers 95 %; fewer means over-confident, all of them too cautious."""
    e = np.asarray(errors, float)
    if len(e) == 0:
        return float("nan")
    nees = np.einsum("ki,ki->k", e, np.linalg.solve(np.asarray(covs, float) + COV_FLOOR, e[:, :, None])[:, :, 0])
    return float(np.mean(nees <= quantile))


def summarize(values):
    """mean, median, 95th percentile (nan for no values)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return {"mean": float("nan"), "median": float("nan"), "p95": float("nan")}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p95": float(np.percentile(v, 95))}


def format_errors(pos, ang) -> str:
    """One line: position error in cm and angle error in deg, mean / median / p95."""
    p, a = summarize(pos), summarize(np.degrees(ang))
    return (f"position error mean {100 * p['mean']:.1f} cm, median {100 * p['median']:.1f} cm, "
            f"p95 {100 * p['p95']:.1f} cm; angle error mean {a['mean']:.1f} deg, "
            f"median {a['median']:.1f} deg, p95 {a['p95']:.1f} deg ({len(pos)} frames)")


def time_to_localize(steps, max_position=0.20, max_angle=np.radians(10.0)):
    """Seconds from the first frame until the estimate is first within max_position m
    and max_angle rad of the truth; None if it never is."""
    with_truth = [s for s in steps if s.truth is not None]
    pos, ang = pose_errors(with_truth)
    ok = np.flatnonzero((pos < max_position) & (ang < max_angle))
    if len(ok) == 0:
        return None
    return with_truth[ok[0]].t - with_truth[0].t


FIX_XY, FIX_THETA = 0.20, math.radians(10.0)  # m, rad: "within 20 cm / 10 deg", a fix
JUMP = 1.0  # m: an estimate that moves this much more than the truth did between two updates jumped


@dataclass(frozen=True)
class Track:
    """A run's estimates against its truth. Over every update: `mean`, `median`, `p95` (m) and
    `within` (the share within 20 cm / 10 deg). From the first fix (the first update within
    20 cm / 10 deg) on: `first_fix_s` (s after the first update; inf: never), and the same
    figures after it (`*_after`), its largest error, and `jumps` (updates at which the estimate
    moved over 1 m more than the truth did)."""

    mean: float
    median: float
    p95: float
    within: float
    first_fix_s: float
    mean_after: float
    median_after: float
    p95_after: float
    max_after: float
    within_after: float
    jumps: int
    updates: int
    first: int | None  # the index of the first fix


def track(t, estimate, truth):
    """Track of estimates (K, 3) and truth (K, 3) (x, y m, theta rad) at times t (K,) s."""
    t, e, g = (np.asarray(a, float) for a in (t, estimate, truth))
    err = np.hypot(e[:, 0] - g[:, 0], e[:, 1] - g[:, 1])
    dth = np.abs(wrap_angle(e[:, 2] - g[:, 2]))
    ok = (err <= FIX_XY) & (dth <= FIX_THETA)
    if not len(err):
        nan = float("nan")
        return Track(nan, nan, nan, nan, math.inf, nan, nan, nan, nan, 0.0, 0, 0, None)
    first = int(np.argmax(ok)) if ok.any() else None
    moved = np.hypot(np.diff(e[:, 0]), np.diff(e[:, 1])) - np.hypot(np.diff(g[:, 0]), np.diff(g[:, 1]))
    p = summarize(err)
    if first is None:
        return Track(p["mean"], p["median"], p["p95"], 0.0, math.inf, math.inf, math.inf, math.inf, math.inf, 0.0, 0,
                     len(err), None)
    a = summarize(err[first:])
    return Track(p["mean"], p["median"], p["p95"], float(ok.mean()), float(t[first] - t[0]), a["mean"], a["median"],
                 a["p95"], float(err[first:].max()), float(ok[first:].mean()), int(np.sum(moved[first:] > JUMP)),
                 len(err), first)
