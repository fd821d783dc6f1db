"""Localization on real laser logs: import, a map from the even scans, the odd
scans localized in it (off-board; `legged-mcl bench --laser-logs`, tests).

Per run: time to the first fix (the first scan whose estimate is within 20 cm
and 10 deg of the log's corrected pose), the share of scans within 20 cm / 10
deg after it, the median and maximum error after it, the number of jumps (the
estimate moving over 1 m more than the truth did between two scans) and the
time per scan, and how often the error lies inside the estimate's own 95 %
covariance ellipsoid (`tools.metrics.covered`: confidence that matches the
evidence covers 95 %). The corrected poses are a SLAM result: errors against them
measure agreement with it.
"""

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from onboard.angles import wrap_angle
from onboard.errors import LeggedMclError
from onboard.logs.log_format import LogReader
from tools.metrics import covered, track


@dataclass
class LogRun:
    first_fix_s: float  # s since the first scan (inf: never)
    within: float  # share of scans after the first fix within 20 cm / 10 deg
    median_cm: float  # after the first fix
    max_cm: float
    jumps: int
    ms_per_scan: float
    scans: int
    covered: float  # share of scans after the first fix whose error is inside the estimate's 95 % ellipsoid


def prepare(log_gz, workdir):
    """(imported log, map YAML from its even scans) in `workdir`, made once."""
    from tools.cli import main

    name = os.path.basename(log_gz).split(".")[0]
    log, yaml = os.path.join(workdir, f"{name}.log"), os.path.join(workdir, f"{name}-even.yaml")
    for done, argv in ((log, ["import", "carmen", log_gz, "--out", log]),
                       (yaml, ["map", "from-log", log, "--scans", "even", "--out", yaml])):
        if not os.path.exists(done) and main(argv) != 0:
            raise LeggedMclError(f"{log_gz}: `legged-mcl {' '.join(argv[:2])}` failed (said above)")
    return log, yaml


def odd_scan_records(log):
    """(header, records): the log with its even scans (and their truth) left out."""
    reader = LogReader(log)
    out, k, held_truth = [], 0, None
    for rec in reader:
        if rec.get("type") == "truth":
            held_truth = rec  # goes out with its scan, if that scan is kept
            continue
        if rec.get("type") == "scan":
            k += 1
            if k % 2 == 1:  # scans 0, 2, ... (the even ones, counting from 0) built the map
                held_truth = None
                continue
            if held_truth is not None:
                out.append(held_truth)
                held_truth = None
        out.append(rec)
    return reader.header, out


def localize(header, records, map_yaml, seed=0, particles=None, start=None, robot=None):
    """One replay of `records` in `map_yaml` as `legged-mcl replay` runs it; `start`: None
    (uniform) or "truth" (a Gaussian at the first scan's corrected pose). Returns LogRun."""
    from onboard.runtime.driver import sensor_steps
    from onboard.runtime.settings import build_driver, settings_from_header, with_overrides

    s = with_overrides(settings_from_header(header), robot=robot, map=map_yaml, seed=seed, particles=particles)
    driver = build_driver(s)
    if start == "truth":  # placed at the first corrected pose: what came before it does not matter
        at = next(i for i, r in enumerate(records) if r.get("type") == "truth")
        first, records = records[at], records[at:]
        driver.reset((first["x"], first["y"], first["theta"]), 0.1, 0.05)
    rows, t_first, t0 = [], None, time.perf_counter()
    for step in sensor_steps(driver, iter(records)):
        if step.truth is None:
            continue
        e = step.estimate
        t_first = step.t if t_first is None else t_first
        rows.append((step.t, e.x, e.y, e.theta, *step.truth, *np.ravel(e.cov)))
    elapsed = time.perf_counter() - t0
    a = np.array(rows)
    tr = track(a[:, 0], a[:, 1:4], a[:, 4:7])
    after = slice(tr.first, None) if tr.first is not None else slice(0, 0)
    dth = wrap_angle(a[:, 3] - a[:, 6])
    return LogRun(first_fix_s=tr.first_fix_s, within=tr.within_after, median_cm=100 * tr.median_after,
                  max_cm=100 * tr.max_after, jumps=tr.jumps, ms_per_scan=1000 * elapsed / len(a), scans=len(a),
                  covered=covered(np.column_stack([a[:, 1] - a[:, 4], a[:, 2] - a[:, 5], dth])[after],
                                  a[after, 7:].reshape(-1, 3, 3)))


SPREAD_BOXES = ((1.0, 0.5), (0.10, math.radians(2.0)))  # (half-width m, half-width rad) around the corrected pose
SPREAD_STEPS = 21  # poses per axis of each box's grid


def likelihood_spread(records, map_yaml, robot, every=5, boxes=SPREAD_BOXES, steps=SPREAD_STEPS):
    """How sharply one scan's tempered likelihood picks out the corrected pose: for every
    `every`-th scan with a corrected pose before it, the sensor model's log-likelihood on a
    steps^3 grid of poses over each box (+-xy m, +-theta rad) around that pose, max minus
    min, in log10. Returns {"tempered": (scans, boxes), "every beam": (scans, boxes)}: the
    model as `robot.scan.model` configures it, and with every selected beam counted whole."""
    from onboard.laser.occupancy_map import load_map
    from onboard.laser.scan_localizer import scan_arrays
    from onboard.laser.scan_model import select_beams, tempered_log_likelihood

    grid, cfg = load_map(map_yaml), robot.scan.model
    unit = np.linspace(-1.0, 1.0, steps)
    cube = np.array(np.meshgrid(unit, unit, unit, indexing="ij")).reshape(3, -1)  # (3, steps^3) in [-1, 1]
    tempered, whole, truth, k = [], [], None, 0
    for rec in records:
        if rec.get("type") == "truth":
            truth = np.array([rec["x"], rec["y"], rec["theta"]], float)
        elif rec.get("type") == "scan" and truth is not None:
            k += 1
            if k % every == 0:
                beams = select_beams(*scan_arrays(rec), cfg)
                rows = [tempered_log_likelihood(truth[:, None] + cube * np.array([[xy], [xy], [th]]), beams, grid, cfg)
                        for xy, th in boxes]
                tempered.append([np.ptp(t) for t, _ in rows])
                whole.append([np.ptp(h) for _, h in rows])
            truth = None
    return {"tempered": np.array(tempered) / math.log(10), "every beam": np.array(whole) / math.log(10)}
