"""A plain range-bearing EKF with known correspondences: the textbook reference the
landmark filter is measured against on real logs (`legged-mcl bench --landmark-logs`).

Probabilistic Robotics (Thrun, Burgard and Fox), EKF localization with known
correspondences (table 7.2), driven by our odometry increments instead of velocity
commands:
- predict: x' = compose(x, u) at the mid-point heading (eq. 1's deterministic part),
  P' = G P G^T + V M V^T, M = diag(st^2, st^2, sr^2) from the motion model's noise
  (onboard.filter.motion_model.motion_sigmas);
- update, one observation at a time: z = (range, bearing), h(x) = (|l - p|, atan2 - theta),
  Q = diag((distance_sigma * range)^2, bearing_sigma^2) (the sensor model's sigmas: the
  distance error is relative), the innovation's bearing wrapped.
No gating, no outlier model, no tempering: the textbook filter, started at the true pose.
"""

import math
import time

import numpy as np

from onboard.angles import wrap_one
from onboard.filter.motion_model import motion_sigmas
from onboard.landmarks.sensor_model import bearing_sigma

START_SIGMA = (0.01, 0.01)  # m, rad: the start's spread (at the true pose)
MAX_DT = 1.0  # s: a longer gap between odometry records counts as this (as the particle filter's)


def run_ekf(field, records, cfg, start):
    """Estimates (t, x, y, theta, truth x, y, theta) after every `landmarks` record that has
    truth, and the seconds it took; `cfg` a FilterConfig (its motion and sensor sigmas),
    `start` the true (x, y, theta) to start from. Distances are used as the records give them."""
    sb, sd = bearing_sigma(cfg.sensor), cfg.sensor.distance_sigma
    x = np.array(start, float)
    P = np.diag([START_SIGMA[0] ** 2, START_SIGMA[0] ** 2, START_SIGMA[1] ** 2])
    rows, truth, last_t = [], None, None
    xy = {lm.id: (lm.x, lm.y) for lm in field.landmarks}
    t0 = time.perf_counter()
    for rec in records:
        kind = rec.get("type")
        if kind == "odometry":
            dx, dy, dth = rec["dx"], rec["dy"], rec["dtheta"]
            dt = 0.0 if last_t is None else min(max(rec["t"] - last_t, 0.0), MAX_DT)
            last_t = rec["t"]
            st, sr = motion_sigmas(dx, dy, dth, dt, cfg.motion)
            mid = x[2] + 0.5 * dth
            c, s = math.cos(mid), math.sin(mid)
            ax, ay = -s * dx - c * dy, c * dx - s * dy
            G = np.array([[1.0, 0.0, ax], [0.0, 1.0, ay], [0.0, 0.0, 1.0]])
            V = np.array([[c, -s, 0.5 * ax], [s, c, 0.5 * ay], [0.0, 0.0, 1.0]])
            x = np.array([x[0] + c * dx - s * dy, x[1] + s * dx + c * dy, wrap_one(x[2] + dth)])
            P = G @ P @ G.T + (V * np.array([st * st, st * st, sr * sr])) @ V.T
        elif kind == "truth":
            truth = (rec["x"], rec["y"], rec["theta"])
        elif kind == "landmarks":
            for o in rec["observations"]:
                if o.get("landmark") not in xy or o.get("distance") is None:
                    continue
                lx, ly = xy[o["landmark"]]
                ddx, ddy = lx - x[0], ly - x[1]
                q = max(ddx * ddx + ddy * ddy, 1e-12)
                r = math.sqrt(q)
                H = np.array([[-ddx / r, -ddy / r, 0.0], [ddy / q, -ddx / q, -1.0]])
                Q = np.diag([(sd * o["distance"]) ** 2, sb * sb])
                S = H @ P @ H.T + Q
                K = P @ H.T @ np.linalg.inv(S)
                v = np.array([o["distance"] - r, wrap_one(o["bearing"] - (math.atan2(ddy, ddx) - x[2]))])
                x = x + K @ v
                x[2] = wrap_one(x[2])
                P = (np.eye(3) - K @ H) @ P
            if truth is not None:
                rows.append((rec["t"], x[0], x[1], x[2], *truth))
    return np.array(rows, float).reshape(-1, 7), time.perf_counter() - t0
