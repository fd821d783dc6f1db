"""Fitting the filter's noise from logs with ground truth: `legged-mcl calib noise LOG...`.

Sensor (docs/calibration.md, "Noise"): every observation of a landmark in a frame
with truth gives a bearing residual (measured minus the bearing from the true pose,
rad, wrapped) and, with a distance, a distance residual ln(d_meas / d_true) (the
sensor model's relative error; raw distances corrected by the calibration first).
Each set is fitted by EM as a Gaussian plus outliers uniform over the span the
sensor model assumes for them (sensor_model.BEARING_SPAN, LOG_DISTANCE_SPAN): its
mean, standard deviation and outlier share. The mean is not modelled by the filter,
so the sigma written is sqrt(sigma^2 + mean^2). The correlation time: readings of
one landmark in consecutive frames, their inlier residuals' correlation in bins of
the time between them, fitted as rho = exp(-dt / time).

Motion: the truth cut into windows of 1, 2, 4, ... 32 s; in each, the odometry
dead-reckoned from the true start pose, its error against the true end pose
(robot frame at the start: along, across, heading). The motion model's spread of
such a window is linear in its six variance densities (MotionNoise's coefficients
squared), to first order in the noise:
  P = (a |d| + b |dtheta| + c dt) diag(1, 1, 0)  +  sum_k (alpha |dtheta_k| + beta |d_k| + gamma dt_k) v_k v_k^T,
  v_k = (-(y_end - y_k), x_end - x_k, 1)
(translation noise is isotropic in the robot frame; a heading error at step k
turns the rest of the path about p_k). The densities maximize the windows'
Gaussian likelihood, each window length weighted equally (so the long windows,
where the cloud must grow honestly over a stretch without sightings, count as much
as the many short ones), by the multiplicative update for variance components
(theta_c <- theta_c sum tr(P^-1 P_c P^-1 e e^T) / sum tr(P^-1 P_c), which keeps
them >= 0 and never lowers the likelihood); windows beyond the chi-square 99.9 %
quantile are left out and the fit repeated.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from calib.fit import CalibrationError
from calib.odometry import TRUTH_GAP, truth_windows
from onboard.angles import wrap_angle
from onboard.filter.config import MotionNoise
from onboard.filter.particle_filter import chi2_quantile

WINDOWS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)  # s: the motion fit's window lengths
MIN_RESIDUALS = 30  # of bearings (and of distances, to fit them)
MIN_WINDOWS = 20  # motion windows over all lengths
SKIP_AFTER = 6.0  # s after a disturbance (a simulator's kick or kidnap) not used
MAX_TRUTH_AGE = 0.05  # s: a frame is paired with a truth record at most this much older
CORRELATION_BINS = 4  # bins of the typical interval between readings of a landmark


@dataclass
class Residuals:
    """One fit's inputs: per observation, its residuals and where it came from."""

    bearing: list = field(default_factory=list)  # rad
    distance: list = field(default_factory=list)  # ln(d_meas / d_true), NaN when none
    t: list = field(default_factory=list)  # s
    landmark: list = field(default_factory=list)  # index into the field's landmarks
    log: list = field(default_factory=list)  # which log (correlations stay within one)


def observation_residuals(steps, field, calibration=None, out=None, log_index=0):
    """Residuals of every observation in the driver's `steps` (onboard.runtime.driver.Step)
    whose truth is at its frame's time; a non-unique landmark is taken as the look-alike
    nearest its bearing. `calibration` corrects raw distances first (None: as given)."""
    out = out if out is not None else Residuals()
    xy = field.xy
    for step in steps:
        if step.truth is None or not step.observations:
            continue
        x, y, theta = step.truth
        for o in step.observations:
            i = field.index.get(o.get("landmark")) if isinstance(o, dict) else None
            b = o.get("bearing") if i is not None else None
            if not isinstance(b, (int, float)) or not math.isfinite(b):
                continue
            candidates = field.look_alikes(i)
            expected = np.arctan2(xy[candidates, 1] - y, xy[candidates, 0] - x) - theta
            residual = wrap_angle(b - expected)
            j = int(np.argmin(np.abs(residual)))
            i = int(candidates[j])
            d = o.get("distance")
            r = math.nan
            if isinstance(d, (int, float)) and math.isfinite(d) and d > 0:
                if calibration is not None:
                    d = calibration.correct_one(float(d), field.landmarks[i].kind)[0]
                true_d = math.hypot(xy[i, 0] - x, xy[i, 1] - y)
                if d > 0 and true_d > 0:
                    r = math.log(d / true_d)
            out.bearing.append(float(residual[j]))
            out.distance.append(r)
            out.t.append(float(step.t))
            out.landmark.append(i)
            out.log.append(log_index)
    return out


@dataclass(frozen=True)
class GaussianWithOutliers:
    mean: float
    sigma: float  # of the Gaussian part
    outlier_rate: float
    n: int

    @property
    def total_sigma(self) -> float:
        """What the filter should take: the mean, which it does not model, counted as noise."""
        return math.hypot(self.sigma, self.mean)


def fit_with_outliers(e, span, iterations=200):
    """EM for e (n,) ~ (1 - rate) N(mean, sigma^2) + rate U(span): GaussianWithOutliers, and each
    residual's probability of being an inlier."""
    e = np.asarray(e, float)
    mean = float(np.median(e))
    sigma = max(1.4826 * float(np.median(np.abs(e - mean))), 1e-6)
    rate = 0.05
    for _ in range(iterations):
        g = (1.0 - rate) * np.exp(-0.5 * ((e - mean) / sigma) ** 2) / (math.sqrt(2.0 * math.pi) * sigma)
        inlier = g / (g + rate / span)
        w = float(inlier.sum())
        new_mean = float(np.dot(inlier, e) / w)
        new_sigma = max(math.sqrt(float(np.dot(inlier, (e - new_mean) ** 2)) / w), 1e-6)
        new_rate = min(max(1.0 - w / len(e), 1e-4), 0.5)
        done = abs(new_sigma - sigma) < 1e-7 * sigma and abs(new_mean - mean) < 1e-7 * sigma
        mean, sigma, rate = new_mean, new_sigma, new_rate
        if done:
            break
    return GaussianWithOutliers(mean, sigma, rate, len(e)), inlier


def correlation_time(t, landmark, log, e, inlier, fit):
    """(time s, the interval between consecutive readings of a landmark it was fitted at, rho
    of the first bin): the correlation of consecutive inlier readings of one landmark, in bins
    of the typical interval, fitted as exp(-dt / time). 0 when they are not correlated."""
    t, e = np.asarray(t, float), np.asarray(e, float)
    order = np.lexsort((t, np.asarray(landmark), np.asarray(log)))
    t, e, ok = t[order], e[order], (np.asarray(inlier) > 0.5)[order] & np.isfinite(e[order])
    key = np.asarray(log)[order] * 100000 + np.asarray(landmark)[order]
    pair = (key[1:] == key[:-1]) & ok[1:] & ok[:-1] & (t[1:] > t[:-1])
    dt = (t[1:] - t[:-1])[pair]
    if len(dt) < MIN_RESIDUALS:
        return 0.0, math.nan, math.nan
    a, b = (e[:-1][pair] - fit.mean) / fit.sigma, (e[1:][pair] - fit.mean) / fit.sigma
    step = float(np.median(dt))
    lags, rhos = [], []
    for k in range(CORRELATION_BINS):
        m = (dt > k * step * 1.5 if k else dt > 0) & (dt <= (k + 1) * step * 1.5)
        if m.sum() >= MIN_RESIDUALS:
            rho = float(np.mean(a[m] * b[m]) / math.sqrt(np.mean(a[m] ** 2) * np.mean(b[m] ** 2)))
            lags.append(float(np.median(dt[m])))
            rhos.append(rho)
    if not rhos or rhos[0] <= 0.05:
        return 0.0, step, rhos[0] if rhos else math.nan
    x = np.array(lags)
    y = -np.log(np.clip(rhos, 0.05, 0.999))
    keep = np.array(rhos) > 0.05
    rate = float(np.dot(x[keep], y[keep]) / np.dot(x[keep], x[keep]))  # -ln rho = dt / time, through the origin
    return (1.0 / rate if rate > 0 else 0.0), step, rhos[0]


@dataclass
class MotionWindows:
    """Per window: its error e (3,), and its spread per unit of each density (6, 3, 3)."""

    errors: list = field(default_factory=list)
    units: list = field(default_factory=list)
    length: list = field(default_factory=list)  # s: the window length it was cut for


LAGS = np.arange(0.0, 1.001, 0.01)  # s: the odometry lags tried
LAG_STEP = 0.05  # s: the grid the turn rates are compared on


def turn_rates(series, lag=0.0):
    """(true, reported) turn rates (rad/s) of one log's series on a regular grid over its truth,
    the reported ones taken to happen `lag` s after their records; truth gaps left out."""
    T, O, _ = series
    if len(T) < 3 or len(O) < 3:
        return np.zeros(0), np.zeros(0)
    t = np.arange(T[0, 0] + 1.0, T[-1, 0] - 1.0, LAG_STEP)
    j = np.clip(np.searchsorted(T[:, 0], t), 1, len(T) - 1)
    t = t[T[j, 0] - T[j - 1, 0] <= TRUTH_GAP]
    true_heading = np.interp(t, T[:, 0], T[:, 3])
    reported = np.interp(t, O[:, 0] + lag, np.cumsum(O[:, 3]))
    return np.gradient(true_heading, t), np.gradient(reported, t)


def odometry_lag(all_series, lags=LAGS):
    """The lag (s) at which the reported turn rates best match the true ones (their correlation,
    over every log), and that correlation; (0, nan) when the robot hardly turned."""
    best = (0.0, math.nan)
    for lag in lags:
        pairs = [turn_rates(s, lag) for s in all_series]
        a = np.concatenate([p[0] for p in pairs])
        b = np.concatenate([p[1] for p in pairs])
        if len(a) < MIN_WINDOWS or np.std(a) < 1e-3 or np.std(b) < 1e-3:
            return 0.0, math.nan
        rho = float(np.corrcoef(a, b)[0, 1])
        if not math.isfinite(best[1]) or rho > best[1]:
            best = (float(lag), rho)
    return best


def motion_windows(series, lengths=WINDOWS, skip_after=SKIP_AFTER, out=None, lag=0.0):
    """The windows of one log's series (calib.odometry.series_of: truth, odometry, disturbance
    times), for every window length; the odometry taken to happen `lag` s after its records."""
    out = out if out is not None else MotionWindows()
    T = series[0]
    for length in lengths:
        for i, j, odometry in truth_windows(series, length, skip_after, lag):
            if odometry is not None:
                e, units = _window(T[i], T[j], odometry)
                out.errors.append(e)
                out.units.append(units)
                out.length.append(length)
    return out


def _window(start, end, odometry):
    """The error (along, across, heading) of dead reckoning from the true `start` (t, x, y,
    theta unwrapped) against the true `end`, and its spread per unit density (6, 3, 3)."""
    _, dx, dy, dth = odometry.T
    heading = np.cumsum(dth)
    mid = heading - 0.5 * dth  # each increment at its mid-point heading, as the motion model composes it
    c, s = np.cos(mid), np.sin(mid)
    px, py = np.cumsum(c * dx - s * dy), np.cumsum(s * dx + c * dy)
    x, y, th = float(px[-1]), float(py[-1]), float(heading[-1])
    c0, s0 = math.cos(start[3]), math.sin(start[3])
    ex, ey = end[1] - start[1], end[2] - start[2]
    e = np.array([c0 * ex + s0 * ey - x, -s0 * ex + c0 * ey - y, float(wrap_angle(end[3] - start[3] - th))])
    d, turn = np.hypot(dx, dy), np.abs(dth)
    dt = np.clip(np.diff(np.r_[start[0], odometry[:, 0]]), 0.0, 1.0)
    # where each increment starts: a heading error there turns the rest of the path about it
    v = np.stack([-(y - np.r_[0.0, py[:-1]]), x - np.r_[0.0, px[:-1]], np.ones(len(dx))])  # (3, K)
    units = np.zeros((len(DENSITIES), 3, 3))
    for k, amount in enumerate((d, turn, dt)):  # translation densities: per m, per rad, per s
        units[k, 0, 0] = units[k, 1, 1] = float(amount.sum())
    for k, amount in enumerate((turn, d, dt)):  # rotation densities: per rad, per m, per s
        units[3 + k] = (v * amount) @ v.T
    return e, units


# MotionNoise's coefficients in the order of the units above
DENSITIES = ("trans_per_metre", "trans_per_radian", "trans_per_second", "rot_per_radian", "rot_per_metre",
             "rot_per_second")
FLOOR = 1e-10  # a density's least variance: a coefficient the data says nothing of stays tiny, not exactly 0


@dataclass(frozen=True)
class MotionFit:
    noise: MotionNoise
    windows: int  # used
    outliers: int  # left out
    covered: dict  # window length s -> share of its windows inside the 95 % ellipsoid


def fit_motion(windows, iterations=300):
    """MotionFit of MotionWindows (several logs')."""
    e = np.array(windows.errors, float).reshape(-1, 3)
    units = np.array(windows.units, float).reshape(-1, len(DENSITIES), 3, 3)
    length = np.array(windows.length, float)
    if len(e) < MIN_WINDOWS:
        raise CalibrationError(f"only {len(e)} windows of odometry with truth (need {MIN_WINDOWS}): record longer, "
                               "with the robot moving")
    keep = np.ones(len(e), bool)
    theta = np.full(len(DENSITIES), 1e-4)
    for _ in range(3):
        theta = _variance_components(e[keep], units[keep], length[keep], theta, iterations)
        P = np.einsum("c,wcij->wij", theta, units) + np.diag([1e-8, 1e-8, 1e-10])
        m2 = np.einsum("wi,wi->w", e, np.linalg.solve(P, e[:, :, None])[:, :, 0])
        new = m2 <= float(chi2_quantile(3, 3.09))  # the 99.9 % quantile
        if (new == keep).all():
            break
        keep = new
    covered = {float(L): float(np.mean(m2[keep & (length == L)] <= 7.815)) for L in np.unique(length)
               if (keep & (length == L)).any()}
    noise = MotionNoise(**{name: math.sqrt(float(v)) for name, v in zip(DENSITIES, theta)})
    return MotionFit(noise, int(keep.sum()), int((~keep).sum()), covered)


def _variance_components(e, units, length, theta, iterations):
    """Densities theta (6,) maximizing the weighted Gaussian likelihood of the errors e (W, 3)
    under P = sum_c theta_c units_c, each window length weighing the same in all."""
    lengths, counts = np.unique(length, return_counts=True)
    w = 1.0 / counts[np.searchsorted(lengths, length)]
    ee = e[:, :, None] * e[:, None, :]
    for _ in range(iterations):
        P = np.einsum("c,wcij->wij", theta, units) + np.diag([1e-8, 1e-8, 1e-10])
        Pinv = np.linalg.inv(P)
        B = Pinv @ ee @ Pinv
        num = np.einsum("w,wcij,wji->c", w, units, B)  # tr(P_c P^-1 e e^T P^-1)
        den = np.einsum("w,wij,wcji->c", w, Pinv, units)  # tr(P^-1 P_c)
        new = np.maximum(theta * num / np.maximum(den, 1e-300), FLOOR)
        if np.all(np.abs(new - theta) <= 1e-6 * theta):
            theta = new
            break
        theta = new
    return theta
