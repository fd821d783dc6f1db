"""A small dataset in UTIAS MRCLAM's shape (tests/test_mrclam.py): two robots driving among
six barcoded landmarks, with known noise, written as the dataset's text files.

Robot 1's files are plain `.dat`, robot 2's gzipped; both robots see each other now and
then (sightings an import drops and counts) and an unknown barcode once a minute. The true
motion is the commanded (v, w) integrated along arcs, plus a random walk with known noise
densities (MOTION), and the truth lags the commands by LAG s; sightings are 4 a second,
their bearings and ranges with known noise (BEARING_SIGMA rad, RANGE_SIGMA relative).
"""

import gzip
import math

import numpy as np

LANDMARKS = {6: (0.0, 0.0), 7: (4.0, 0.5), 8: (4.5, 4.0), 9: (0.5, 4.5), 10: (2.0, -0.5), 11: (-0.5, 2.0)}
BARCODES = {1: 5, 2: 14, 6: 63, 7: 81, 8: 7, 9: 70, 10: 45, 11: 27}
BEARING_SIGMA = 0.01  # rad
RANGE_SIGMA = 0.03  # relative
MOTION = {"trans_per_metre": 0.05, "rot_per_radian": 0.08, "rot_per_second": 0.02}  # the true noise densities
LAG = 0.2  # s: the robot moves this long after its command
ODOMETRY_RATE, TRUTH_RATE, CAMERA_RATE = 67.0, 100.0, 4.0  # rows per second
FOV = math.radians(30.0)  # half the camera's field of view
MAX_RANGE = 6.0  # m
UNKNOWN_BARCODE = 99
HEADER = "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset (synthetic, for tests)\n# {}\n"


def drive(cmd, start, rng):
    """Truth (t, x, y, theta) at TRUTH_RATE: the commands LAG s late along arcs, with the noise MOTION."""
    dt = 1.0 / TRUTH_RATE
    t_end = cmd[-1, 0]
    x, y, th = start
    out, t = [(0.0, x, y, th)], 0.0
    while t < t_end - dt:
        i = max(np.searchsorted(cmd[:, 0], t - LAG, side="right") - 1, 0)
        v, w = cmd[i, 1], cmd[i, 2]
        if t - LAG < 0:
            v = w = 0.0
        d = v * dt
        turn = w * dt
        along, across = MOTION["trans_per_metre"] * math.sqrt(abs(d)) * rng.standard_normal(2)  # isotropic
        r_noise = math.sqrt(MOTION["rot_per_radian"] ** 2 * abs(turn) + MOTION["rot_per_second"] ** 2 * dt) * \
            rng.standard_normal()
        mid = th + 0.5 * turn
        c, s = math.cos(mid), math.sin(mid)
        x += (d + along) * c - across * s
        y += (d + along) * s + across * c
        th = math.remainder(th + turn + r_noise, 2 * math.pi)
        t += dt
        out.append((t, x, y, th))
    return np.array(out)


def steered(duration, start, rng):
    """Commands that keep the robot among the landmarks, and its truth: each 2 s command is
    re-drawn (up to 20 times) until the truth it gives stays inside the landmarks' box."""
    lo = np.min(list(LANDMARKS.values()), axis=0) + 0.5
    hi = np.max(list(LANDMARKS.values()), axis=0) - 0.5
    cmd_rows, truth_rows = [], [np.array([[0.0, *start]])]
    state = np.array(start, float)
    t = 0.0
    while t < duration:
        for attempt in range(20):
            v, w = rng.uniform(0.03, 0.1), rng.uniform(-0.35, 0.35)
            ahead = state.copy()
            ok = True
            for _ in range(40):
                ahead[2] += w * 0.05
                ahead[0] += v * 0.05 * math.cos(ahead[2])
                ahead[1] += v * 0.05 * math.sin(ahead[2])
                ok &= bool(np.all(ahead[:2] > lo) and np.all(ahead[:2] < hi))
            if ok:
                break
        if not ok:
            v, w = 0.0, 0.35
        seg = []
        end = t + 2.0
        while t < end:
            seg.append((t, v, w))
            t += rng.uniform(0.8, 1.2) / ODOMETRY_RATE
        cmd_rows.extend(seg)
        state = ahead if ok else state
    cmd = np.array(cmd_rows)
    return cmd, drive(cmd, start, rng)


def sightings(truth, others, rng):
    """Rows (t, barcode, range, bearing): every landmark (and the other robot, `others` (n, 4)
    truth) in the field of view at CAMERA_RATE, with known noise; an unknown barcode now and then."""
    rows = []
    for t in np.arange(1.0, truth[-1, 0] - 1.0, 1.0 / CAMERA_RATE):
        x, y = (np.interp(t, truth[:, 0], truth[:, k]) for k in (1, 2))
        th = np.interp(t, truth[:, 0], np.unwrap(truth[:, 3]))
        stamp = round(float(t), 3)
        seen = [(BARCODES[s], xy) for s, xy in LANDMARKS.items()]
        if others is not None:
            seen.append((BARCODES[2], (np.interp(t, others[:, 0], others[:, 1]), np.interp(t, others[:, 0],
                                                                                          others[:, 2]))))
        for barcode, (lx, ly) in seen:
            d = math.hypot(lx - x, ly - y)
            b = math.remainder(math.atan2(ly - y, lx - x) - th, 2 * math.pi)
            if d < MAX_RANGE and abs(b) < FOV:
                rows.append((stamp, barcode, d * (1.0 + RANGE_SIGMA * rng.standard_normal()),
                             b + BEARING_SIGMA * rng.standard_normal()))
        if int(t * CAMERA_RATE) % 240 == 0:
            rows.append((stamp, UNKNOWN_BARCODE, 3.0, 0.1))
    return rows


def _write(path, title, rows, fmt, gz=False):
    text = HEADER.format(title) + "".join(fmt.format(*r) + "\n" for r in rows)
    if gz:
        with gzip.open(str(path) + ".gz", "wt") as f:
            f.write(text)
    else:
        with open(path, "w") as f:
            f.write(text)


def write_dataset(folder, duration=240.0, seed=0, t0=1248444187.0):
    """The dataset's files in `folder` (a pathlib.Path); returns {robot: (commands, truth)} (dataset clock)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    _write(folder / "Barcodes.dat", "Barcode Data Format:\n# Subject #    Barcode #", sorted(BARCODES.items()),
           "  {} \t  {}")
    _write(folder / "Landmark_Groundtruth.dat", "Landmark Groundtruth Data Format:\n# Subject #    x [m]    y [m]",
           [(s, x, y, 0.0001, 0.0001) for s, (x, y) in LANDMARKS.items()], "  {} \t {:.8f} \t {:.8f} \t {} \t {}")
    robots = {r: steered(duration, start, rng) for r, start in ((1, (1.0, 1.0, 0.3)), (2, (3.0, 3.0, -2.5)))}
    for r, (cmd, truth) in robots.items():
        other = robots[3 - r][1]
        gz = r == 2
        _write(folder / f"Robot{r}_Odometry.dat", "Odometry Data Format:", [(t0 + t, v, w) for t, v, w in cmd],
               "{:.3f} \t {:.3f} \t {:.3f}", gz)
        _write(folder / f"Robot{r}_Groundtruth.dat", "Robot Groundtruth Data Format:",
               [(t0 + t, x, y, th) for t, x, y, th in truth[::1]], "{:.3f} \t {:.8f} \t {:.8f} \t {:.5f}", gz)
        _write(folder / f"Robot{r}_Measurement.dat", "Measurement Data Format:",
               [(t0 + t, b, d, a) for t, b, d, a in sightings(truth, other, rng)], "{:.3f} \t {} \t {:.3f} \t {:.4f}",
               gz)
    return {r: (cmd, truth) for r, (cmd, truth) in robots.items()}
