"""Fitting the odometry calibration (onboard.runtime.odometry_calibration) from logs
with ground truth: `legged-mcl calib odometry LOG...`.

The truth is cut into windows of `window` s. In each, the reported increments are
turned into the window's starting frame by the true heading at each one (so the
walk's own heading error does not leak into the translation), which makes the
true displacement linear in the two translation scales:

    R(-theta0) (p1 - p0) = forward_scale * sum_k R(phi_k) [dx_k, 0] + sideways_scale * sum_k R(phi_k) [0, dy_k]
    theta1 - theta0      = turn_scale * sum_k dtheta_k + turn_per_metre * sum_k hypot(dx_k, dy_k)

Both are solved by least squares over the windows, the windows whose residual
lies beyond 3 robust standard deviations left out (the `inliers` rule of
calib.fit) and solved again. Windows near a disturbance (a kick, a kidnap, a fall:
the `disturbance` records of a simulator's log, `skip_after` s after each) are not
used. A parameter the data cannot determine (no sideways walking, no turning) is
left at its identity value and said so.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from calib.fit import CalibrationError, inliers
from onboard.runtime.odometry_calibration import OdometryCalibration

MIN_WINDOWS = 20
MIN_TRAVEL = 10.0  # m of forward (or sideways) walking, over all windows, that determines its scale (5 m gave 3 %)


@dataclass
class OdometryFit:
    calibration: OdometryCalibration
    windows: int  # used
    rejected: int  # left out as outliers
    skipped: int  # near a disturbance, or without odometry
    translation_rms: float  # m per window, after
    translation_rms_before: float  # m per window, with the reported increments as they are
    rotation_rms: float  # rad per window, after
    rotation_rms_before: float
    notes: list = field(default_factory=list)


def series_of(records):
    """(truth (n, 4): t, x, y, unwrapped theta; odometry (m, 4): t, dx, dy, dtheta; disturbance times) of one log."""
    truth, odo, disturbances = [], [], []
    for rec in records:
        kind = rec.get("type")
        if kind == "truth":
            truth.append((rec["t"], rec["x"], rec["y"], rec["theta"]))
        elif kind == "odometry":
            odo.append((rec["t"], rec["dx"], rec["dy"], rec["dtheta"]))
        elif kind == "disturbance":
            disturbances.append(rec["t"])
    T, O = np.array(truth, float).reshape(-1, 4), np.array(odo, float).reshape(-1, 4)
    if len(T):
        T[:, 3] = np.unwrap(T[:, 3])
    return T, O, np.array(disturbances, float)


TRUTH_GAP = 0.5  # s: a window whose truth has a longer gap is not used


def truth_windows(series, window, skip_after=6.0, lag=0.0):
    """One log's series cut into consecutive windows of `window` s of truth: for each, the
    truth rows it starts and ends at, and its odometry rows (taken to happen `lag` s after
    they were reported), or None for a window not to use (near a disturbance: within
    `skip_after` s after one; without odometry; with a gap in the truth)."""
    T, O, D = series
    if len(T) < 2 or not len(O):
        return
    if lag:
        O = O.copy()
        O[:, 0] += lag
    i = 0
    while i < len(T) - 1:
        j = int(np.searchsorted(T[:, 0], T[i, 0] + window - 1e-9))
        if j >= len(T):
            return
        t0, t1 = T[i, 0], T[j, 0]
        near = D.size and np.any((D > t0 - skip_after) & (D <= t1))
        k0, k1 = np.searchsorted(O[:, 0], t0, side="right"), np.searchsorted(O[:, 0], t1, side="right")
        bad = near or k1 == k0 or np.max(np.diff(T[i:j + 1, 0])) > TRUTH_GAP
        yield i, j, None if bad else O[k0:k1]
        i = j


def windows_of(series, window=1.0, skip_after=6.0, lag=0.0):
    """The windows' sums (an array per quantity) of one log's series, its odometry
    taken to happen `lag` s after it was reported."""
    T = series[0]
    out = {k: [] for k in ("ax", "ay", "d", "turn", "dist", "dtheta")}
    out_skipped = 0
    for i, j, o in truth_windows(series, window, skip_after, lag):
        if o is None:
            out_skipped += 1
            continue
        phi = np.interp(o[:, 0], T[:, 0], T[:, 3]) - T[i, 3]  # the true heading at each increment
        c, s = np.cos(phi), np.sin(phi)
        out["ax"].append([np.sum(c * o[:, 1]), np.sum(s * o[:, 1])])
        out["ay"].append([np.sum(-s * o[:, 2]), np.sum(c * o[:, 2])])
        dx, dy = T[j, 1] - T[i, 1], T[j, 2] - T[i, 2]
        c0, s0 = math.cos(T[i, 3]), math.sin(T[i, 3])
        out["d"].append([c0 * dx + s0 * dy, -s0 * dx + c0 * dy])
        out["turn"].append(np.sum(o[:, 3]))
        out["dist"].append(np.sum(np.hypot(o[:, 1], o[:, 2])))
        out["dtheta"].append(T[j, 3] - T[i, 3])
    arrays = {k: np.array(v, float).reshape((-1, 2) if k in ("ax", "ay", "d") else -1) for k, v in out.items()}
    arrays["skipped"] = out_skipped
    return arrays


LAGS = np.arange(0.0, 0.61, 0.02)  # s: the command-to-motion lags tried


def fit_logs(all_series, window=1.0, skip_after=6.0):
    """The fit over several logs' series, at the command-to-motion lag (searched over LAGS)
    that explains the truth best; returns (OdometryFit, lag s)."""
    best = None
    for lag in LAGS:
        fit = fit_odometry(concatenate([windows_of(s, window, skip_after, lag) for s in all_series]), window)
        score = fit.translation_rms / max(fit.translation_rms_before, 1e-9) + \
            fit.rotation_rms / max(fit.rotation_rms_before, 1e-9)
        if best is None or score < best[0]:
            best = (score, fit, float(lag))
    return best[1], best[2]


def fit_odometry(windows, window=1.0) -> OdometryFit:
    """The odometry calibration from the windows of `windows_of` (several logs concatenated)."""
    n = len(windows["turn"])
    if n < MIN_WINDOWS:
        raise CalibrationError(f"only {n} windows of {window:g} s with odometry and truth (need {MIN_WINDOWS}): "
                               "record longer, with the robot walking")
    notes = []
    ax, ay, d = windows["ax"], windows["ay"], windows["d"]
    forward_seen = np.abs(ax).sum() > MIN_TRAVEL  # metres walked of each kind, over all windows
    sideways_seen = np.abs(ay).sum() > MIN_TRAVEL
    # translation: two rows per window (x and y of the window's frame)
    cols = []
    if forward_seen:
        cols.append(ax.reshape(-1))
    if sideways_seen:
        cols.append(ay.reshape(-1))
    if not cols:
        raise CalibrationError("the robot did not walk in these logs: nothing to calibrate")
    fixed = (ax if not forward_seen else 0) + (ay if not sideways_seen else 0)
    A, b = np.stack(cols, 1), (d - fixed).reshape(-1)
    usable = np.ones(n, bool)
    p = np.linalg.lstsq(A, b, rcond=None)[0]
    r = np.linalg.norm((A @ p - b).reshape(n, 2), axis=1)
    usable = inliers(r, usable)
    rows = np.repeat(usable, 2)
    p = np.linalg.lstsq(A[rows], b[rows], rcond=None)[0]
    scales = list(p)
    forward = scales.pop(0) if forward_seen else 1.0
    sideways = scales.pop(0) if sideways_seen else 1.0
    if not sideways_seen:
        notes.append("no sideways walking in these logs: sideways_scale left at 1")
    if not forward_seen:
        notes.append("no forward walking in these logs: forward_scale left at 1")
    # rotation: one row per window
    turn, dist, dth = windows["turn"], windows["dist"], windows["dtheta"]
    turned = np.abs(turn).sum() > 2 * math.pi
    cols = ([turn] if turned else []) + [dist]
    R = np.stack(cols, 1)
    target = dth - (0 if turned else turn)
    q = np.linalg.lstsq(R, target, rcond=None)[0]
    keep = inliers(R @ q - target, np.ones(n, bool))
    q = np.linalg.lstsq(R[keep], target[keep], rcond=None)[0]
    turn_scale = float(q[0]) if turned else 1.0
    coupling = float(q[-1])
    if not turned:
        notes.append("the robot hardly turned in these logs: turn_scale left at 1")
    cal = OdometryCalibration(float(forward), float(sideways), turn_scale, coupling)
    both = usable & keep
    pred = (forward * ax + sideways * ay)[both]
    rot_pred = (turn_scale * turn + coupling * dist)[both]
    return OdometryFit(cal, int(both.sum()), int(n - both.sum()), int(windows["skipped"]),
                       float(np.sqrt(np.mean(np.sum((pred - d[both]) ** 2, axis=1)))),
                       float(np.sqrt(np.mean(np.sum((ax + ay - d)[both] ** 2, axis=1)))),
                       float(np.sqrt(np.mean((rot_pred - dth[both]) ** 2))),
                       float(np.sqrt(np.mean((turn - dth)[both] ** 2))), notes)


def concatenate(parts):
    """The windows of several logs as one."""
    keys = ("ax", "ay", "d", "turn", "dist", "dtheta")
    out = {k: np.concatenate([p[k] for p in parts if len(p[k])]) if any(len(p[k]) for p in parts)
           else np.zeros((0, 2) if k in ("ax", "ay", "d") else 0) for k in keys}
    out["skipped"] = sum(p["skipped"] for p in parts)
    return out
