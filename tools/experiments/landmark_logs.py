"""Localization on real range-bearing landmark logs (off-board; `legged-mcl bench
--landmark-logs`, tests): UTIAS MRCLAM datasets, each robot imported (`legged-mcl
import mrclam`), the noise fitted on the dataset's own logs (`legged-mcl calib noise`),
and every robot localized from a uniform start with the defaults and with that noise,
beside a plain range-bearing EKF started at the true pose (tools/experiments/ekf.py)
with the same noise.

Per run (tools.metrics.track): mean, median and p95 error over every frame; the share
within 20 cm / 10 deg; the first fix; the same after it and the jumps (the estimate
moving over 1 m more than the truth between two frames) after it; the time per frame.
"""

import os
import re
import time
from dataclasses import dataclass

import numpy as np

from onboard.errors import LeggedMclError
from onboard.logs.log_format import LogReader
from tools.metrics import track

ROBOT_FILE = re.compile(r"^Robot(\d+)_Odometry\.dat(\.gz)?$")


def dataset_robots(folder):
    """The robots (numbers) a dataset folder has odometry for."""
    try:
        names = os.listdir(folder)
    except OSError as e:
        raise LeggedMclError(f"{folder}: cannot list: {e.strerror}") from None
    robots = sorted({int(m.group(1)) for m in map(ROBOT_FILE.match, names) if m})
    if not robots:
        raise LeggedMclError(f"{folder}: no RobotN_Odometry.dat(.gz): not an MRCLAM dataset folder")
    return robots


def prepare(folder, workdir):
    """(logs, noise fragment): every robot of the dataset imported into `workdir`, and the
    noise fitted on all of them, made once."""
    from tools.cli import main

    name = os.path.basename(os.path.normpath(folder))
    logs = []
    for robot in dataset_robots(folder):
        log = os.path.join(workdir, f"{name}-robot{robot}.log")
        logs.append(log)
        if not os.path.exists(log) and main(["import", "mrclam", folder, "--robot", str(robot), "--out", log]) != 0:
            raise LeggedMclError(f"{folder}: `legged-mcl import mrclam --robot {robot}` failed (said above)")
    noise = os.path.join(workdir, f"{name}-noise.toml")
    if not os.path.exists(noise) and main(["calib", "noise", *logs, "--out", noise, "--name", name]) != 0:
        raise LeggedMclError(f"{folder}: `legged-mcl calib noise` failed (said above)")
    return logs, noise


@dataclass(frozen=True)
class Run:
    track: object  # tools.metrics.Track
    ms_per_frame: float


def localize(log, robot=None, seed=0):
    """The landmark filter over `log` from a uniform start, as `legged-mcl replay --config` runs it
    (`robot`: a RobotConfig, None: the log's, the defaults for an import). Run over the frames with truth."""
    from onboard.runtime.driver import sensor_steps
    from onboard.runtime.settings import build_driver, settings_from_header, with_overrides, \
        without_uncorrected_distances

    reader = LogReader(log)
    s = without_uncorrected_distances(with_overrides(settings_from_header(reader.header), robot=robot, seed=seed))
    driver = build_driver(s)
    rows, t0 = [], time.perf_counter()
    for step in sensor_steps(driver, reader):
        if step.truth is not None:
            e = step.estimate
            rows.append((step.t, e.x, e.y, e.theta, *step.truth))
    elapsed = time.perf_counter() - t0
    return _run(rows, elapsed)


def reference_ekf(log, robot):
    """The EKF over `log` from its first true pose, with `robot`'s [filter] noise."""
    from onboard.runtime.settings import settings_from_header
    from tools.experiments.ekf import run_ekf

    reader = LogReader(log)
    s = settings_from_header(reader.header)
    records = list(reader)
    start = next((r for r in records if r.get("type") == "truth"), None)
    if start is None:
        raise LeggedMclError(f"{log}: no truth: the EKF starts at the true pose")
    rows, elapsed = run_ekf(s.field, records, robot.filter, (start["x"], start["y"], start["theta"]))
    return _run(rows, elapsed)


def _run(rows, elapsed):
    a = np.array(rows, float).reshape(-1, 7)
    if not len(a):
        raise LeggedMclError("no frame with truth to measure")
    return Run(track(a[:, 0], a[:, 1:4], a[:, 4:7]), 1000.0 * elapsed / len(a))


def summary(runs):
    """Over seeds: the mean of each figure, the worst of mean and p95, the total of jumps."""
    t = [r.track for r in runs]
    avg = lambda name: float(np.mean([getattr(x, name) for x in t]))  # noqa: E731
    worst = lambda name: float(np.max([getattr(x, name) for x in t]))  # noqa: E731
    return {"mean": avg("mean"), "mean_worst": worst("mean"), "median": avg("median"), "p95": avg("p95"),
            "p95_worst": worst("p95"), "within": avg("within"), "first_fix_s": worst("first_fix_s"),
            "mean_after": avg("mean_after"), "mean_after_worst": worst("mean_after"), "p95_after": avg("p95_after"),
            "p95_after_worst": worst("p95_after"), "jumps": int(sum(x.jumps for x in t)),
            "ms_per_frame": float(np.mean([r.ms_per_frame for r in runs])), "frames": t[0].updates}
