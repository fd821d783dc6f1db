"""Run the filter over a log; write one JSON line per camera frame (or scan) and
print a summary.

With no options the filter is the one the log's header records (a runtime
recording carries its robot config, calibration, colour table and seed), so
the estimates are the robot's own; `--verify` checks them against the
`estimate` records the robot wrote. On the robot's arithmetic (the header's
`machine`: architecture, Python, numpy and its kernels, BLAS, C library) every
one must match bit for bit: exit 0, else exit 1 naming the first record where
they part, with both estimates. On other arithmetic (an ARM robot's log on an
x86 laptop) bit-for-bit is not to be had: the replay re-synchronizes from the
robot's `particles` snapshots (docs/log-format.md) and checks every estimate
within `--tolerance` (default 5 cm, 0.05 rad), reporting the largest deviation.
Options override what was recorded (and then the run is no longer the robot's)."""

import contextlib
import json
import math
import sys

import numpy as np

from onboard.angles import wrap_one
from onboard.errors import LeggedMclError, LogError
from onboard.landmarks.config import RAW
from onboard.landmarks.distance_correction import load_calibration
from onboard.landmarks.field import load_field
from onboard.logs import records as R
from onboard.logs.log_format import LogReader
from onboard.runtime.config import load_robot_config
from onboard.runtime.driver import ESTIMATE_KEYS, estimate_record, replay, same_estimate
from onboard.runtime.odometry_calibration import load_odometry_calibration
from onboard.runtime.settings import (build_driver, settings_from_header, with_overrides,
                                      without_uncorrected_distances)

from tools.common import add_filter_options, atomic_output, for_json, refuse_existing, warn_damage
from tools.metrics import format_errors, paired_by_time, pose_errors, time_to_localize



TOLERANCE = (0.05, 0.05)  # m, rad: --verify's default on other arithmetic


def add_arguments(p):
    p.add_argument("log", metavar="LOG")
    p.add_argument("--out", metavar="EST.jsonl", help="estimates, one JSON line per camera frame or scan ('-' for stdout)")
    p.add_argument("--force", action="store_true", help="replace --out's file if it exists")
    p.add_argument("--verify", action="store_true", help="check the estimates against the ones the robot recorded: bit "
                   "for bit on the robot's arithmetic, within --tolerance on other arithmetic; exit 1 if not")
    p.add_argument("--tolerance", metavar="M,RAD", default=",".join(map(str, TOLERANCE)),
                   help="--verify on other arithmetic: the largest position and heading deviation allowed")
    p.add_argument("--resync", action="store_true",
                   help="--verify re-synchronizing from the snapshots even on the robot's arithmetic")
    p.add_argument("--field", help="use this field instead of the log's")
    p.add_argument("--map", metavar="YAML", help="a laser robot's log: use this map instead of the log's")
    p.add_argument("--initial-pose", metavar="X,Y,THETA[,SXY,STHETA]",
                   help="start from a Gaussian cloud there (m, rad; spread default 0.2 m, 0.1 rad) instead of the log's start")
    p.add_argument("--odometry-calibration", metavar="ODOM.toml",
                   help="odometry calibration ([odometry] table; default: --calibration's, else as recorded)")
    add_filter_options(p, seed_default=None, seed_help="filter seed (default: the recorded one)")


def estimate_line(step) -> str:
    """One estimate as a JSON line, at full precision (the robot's own numbers), with its
    covariance as AMCL's PoseWithCovarianceStamped carries it: `covariance`, the 3 x 3 of
    (x, y, theta) row by row (m^2, m rad, rad^2)."""
    rec = estimate_record(step)
    line = {k: rec[k] for k in ("t", *ESTIMATE_KEYS)}
    line["covariance"] = [float(v) for v in np.asarray(step.estimate.cov, float).ravel()]
    return json.dumps(for_json(line), allow_nan=False)  # NaN: null


def _odometry(args):
    """--odometry-calibration's [odometry] table, else --calibration's when it has one; None: as recorded."""
    if args.odometry_calibration:
        return load_odometry_calibration(args.odometry_calibration)
    return load_odometry_calibration(args.calibration, required=False) if args.calibration else None


def settings_of(header, args):
    """The log's recorded settings with the command line's overrides."""
    s = settings_from_header(header, where=f"{args.log}: header")
    s = with_overrides(s, robot=load_robot_config(args.config) if args.config else None,
                       condition=args.condition, seed=args.seed, particles=args.particles,
                       calibration=load_calibration(args.calibration) if args.calibration else None,
                       field=load_field(args.field) if args.field else None, map=args.map,
                       odometry=_odometry(args), initial_pose=args.initial_pose)
    if args.condition is None and ("robot" not in header or args.config):  # the default, as `run` takes it
        s = without_uncorrected_distances(s)
    return s


def run(args):
    if args.verify and any(v is not None for v in (args.config, args.condition, args.calibration, args.seed,
                                                     args.particles, args.field, args.map, args.odometry_calibration,
                                                     args.initial_pose)):
        raise LeggedMclError("--verify checks the recorded run: it takes no option that changes the filter")
    if args.out != "-":
        refuse_existing(args.out, args.force)  # before the replay, not after it
    reader = LogReader(args.log)
    settings = settings_of(reader.header, args)
    driver = build_driver(settings)
    verify = verification_for(reader.header, parse_tolerance(args.tolerance), args.resync) if args.verify else None
    with contextlib.ExitStack() as stack:
        if args.out == "-":
            out = sys.stdout
        elif args.out:  # written beside, renamed on success: a failed replay never destroys an existing file
            out = stack.enter_context(atomic_output(args.out, force=args.force))
        else:
            out = None
        steps, truths = [], []
        for rec, step in replay(driver, reader):
            if isinstance(rec, dict) and rec.get("type") == R.TRUTH:
                truths.append((rec["t"], rec["x"], rec["y"], rec["theta"]))
            if step is not None:
                steps.append(step)
                if out is not None:
                    out.write(estimate_line(step) + "\n")
            if verify is not None:
                verify.check(rec, step, driver)
                if verify.parted:
                    break
    info = sys.stderr if out is sys.stdout else sys.stdout
    summary(args.log, settings, driver, paired_by_time(steps, sorted(truths)), info)
    warn_damage(reader)
    if verify is not None:
        return verify.report(args.log, info)
    return 0


def parse_tolerance(text):
    """--tolerance M,RAD -> (m, rad), two positive numbers."""
    try:
        xy, theta = (float(v) for v in text.split(","))
        if xy > 0 and theta > 0:
            return xy, theta
    except ValueError:
        pass
    raise LeggedMclError(f"--tolerance must be M,RAD, two positive numbers, got {text!r}")


def verification_for(header, tolerance=TOLERANCE, resync=False):
    """A log's check: bit for bit on the robot's arithmetic (or when the log predates
    `machine`), else, or with `resync`, within `tolerance` (m, rad)."""
    from onboard.runtime.machine import differences, fingerprint, same_arithmetic

    recorded, mine = header.get("machine"), fingerprint()
    if not resync and (recorded is None or same_arithmetic(recorded, mine)):
        return Verification()
    return Verification(tolerance=tolerance, why="; ".join(differences(recorded, mine)) or "--resync")


class Verification:
    """Each recorded `estimate` record against the replayed step it follows: bit for bit,
    or, given a `tolerance` (m, rad), within it, the replay re-synchronized from each
    `particles` snapshot (the robot's state after the records before it)."""

    def __init__(self, tolerance=None, why=""):
        self.last = None  # the latest replayed step not yet checked
        self.checked = 0
        self.index = 0  # records after the header
        self.parted = None  # (record index, recorded, replayed or None)
        self.tolerance, self.why = tolerance, why
        self.worst = (0.0, 0.0)  # the largest deviation in position (m) and heading (rad)
        self.beyond = None  # the first (record index, recorded, replayed) beyond the tolerance
        self.synced = self.bad_snapshots = 0

    def check(self, rec, step, driver):
        self.index += 1
        if step is not None:
            self.last = step
        elif isinstance(rec, dict) and rec.get("type") == R.PARTICLES and self.tolerance is not None:
            try:
                driver.loc.restore(rec["state"])
                self.synced += 1
            except ValueError:
                self.bad_snapshots += 1
        elif isinstance(rec, dict) and rec.get("type") == R.ESTIMATE:
            self.checked += 1
            if self.tolerance is None:
                if self.last is None or not same_estimate(self.last, rec):
                    self.parted = (self.index, rec, self.last)
            else:
                self._deviation(rec)
            self.last = None

    def _deviation(self, rec):
        if self.last is None:
            d = (math.inf, math.inf)
        else:
            e = self.last.estimate
            d = (math.hypot(e.x - rec["x"], e.y - rec["y"]), abs(wrap_one(e.theta - rec["theta"])))
        self.worst = tuple(max(a, b) for a, b in zip(self.worst, d))
        if self.beyond is None and (d[0] > self.tolerance[0] or d[1] > self.tolerance[1]):
            self.beyond = (self.index, rec, self.last)

    def result(self) -> dict:
        """The verdict as data (legged-mcl info)."""
        if self.checked == 0:
            return {"verified": None, "why": "no estimate records to verify against"}
        if self.tolerance is None:
            return {"verified": self.parted is None, "mode": "bit for bit", "estimates": self.checked,
                    "first_failure": self.parted[0] if self.parted else None}
        return {"verified": self.beyond is None, "mode": "within tolerance", "estimates": self.checked,
                "why": self.why, "tolerance": f"{100 * self.tolerance[0]:g} cm, {self.tolerance[1]:g} rad",
                "largest_deviation_m": self.worst[0], "largest_deviation_rad": self.worst[1], "snapshots": self.synced,
                "first_failure": self.beyond[0] if self.beyond else None}

    def report(self, log, info):
        if self.checked == 0:
            raise LogError(f"{log}: no estimate records to verify against (not a runtime recording)")
        if self.tolerance is not None:
            return self._report_within(log, info)
        if self.parted is not None:
            index, rec, both = _both(self.parted)
            print(f"{log}: record {index} (t={rec.get('t')}): the replay parts from the robot after "
                  f"{self.checked - 1} matching estimates: {both}", file=info)
            return 1
        print(f"{log}: verified: all {self.checked} estimates match the robot's bit for bit", file=info)
        return 0

    def _report_within(self, log, info):
        print(f"{log}: other arithmetic than the robot's ({self.why}): re-synchronized from {self.synced} "
              f"particle snapshots" + (f" ({self.bad_snapshots} unusable)" if self.bad_snapshots else "")
              + f"; largest deviation {100 * self.worst[0]:.2f} cm, {self.worst[1]:.4f} rad over {self.checked} "
              f"estimates (tolerance {100 * self.tolerance[0]:g} cm, {self.tolerance[1]:g} rad)", file=info)
        if self.synced == 0:
            print(f"{log}: the log has no particle snapshots ([runtime] particle_snapshots): the replay could not "
                  "re-synchronize", file=info)
        if self.beyond is not None:
            index, rec, both = _both(self.beyond)
            print(f"{log}: NOT within the tolerance: first at record {index} (t={rec.get('t')}): {both}", file=info)
            return 1
        print(f"{log}: verified within the tolerance", file=info)
        return 0


def _both(found):
    """(record index, the robot's estimate record, "robot (...), replay (...)") of a difference found."""
    index, rec, step = found
    mine = "no estimate" if step is None else _pose(estimate_record(step))
    return index, rec, f"robot {_pose(rec)}, replay {mine}"


def _pose(rec):
    return "(" + ", ".join(f"{k} {rec.get(k)!r}" for k in ESTIMATE_KEYS) + ")"


def summary(log, settings, driver, steps, info):
    c = driver.counters()
    if settings.kind == "laser":
        print(f"{log}: {len(steps)} scans ({c['scans_used']} used, {c['scans_skipped']} before the robot had "
              f"moved enough), {c['injected']} particles injected, {c['reseeded']} reseeded from reflections; "
              f"{settings.robot.scan.particles} particles, seed {settings.seed}", file=info)
    else:
        cfg, s = settings.filter_config(), driver.loc.stats
        print(f"{log}: {len(steps)} frames, {s.odometry} odometry records, {s.observations} observations "
              f"({s.rejected_observations} rejected), {s.reseeded} particles reseeded, {c['bad_records']} bad records; "
              f"condition {cfg.condition}, {cfg.particles} particles, seed {settings.seed}", file=info)
        for note in settings.notes:
            print(f"note: {note}", file=info)
        if cfg.distance_correction and cfg.distance_updates and settings.calibration.is_identity \
                and cfg.sensor.distances == RAW:
            print("note: distance correction is on but no calibration was recorded or given: the distances are "
                  "used uncorrected (as asked)", file=info)
    if c["internal_errors"]:
        print(f"warning: {c['internal_errors']} internal errors caught (a bug; latest: {driver.errors.last})",
              file=info)
    pos, ang = pose_errors(steps)
    if len(pos):
        print(format_errors(pos, ang), file=info)
        t_loc = time_to_localize(steps)
        print("localized (within 20 cm and 10 deg) after " + (f"{t_loc:.2f} s" if t_loc is not None else "never"),
              file=info)
