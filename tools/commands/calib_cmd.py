"""Distance calibration (eq. 11): samples from logs with ground truth, and a
least-squares polynomial fit written as a calibration file."""

import argparse
import datetime
import os
import math
import sys
import time

import numpy as np

from calib.fit import BAND, CONFIDENCE, MIN_BAND, CalibrationError, calibration_tables, fit_by_kind, fit_statistics, judge, range_bins
from calib.samples import as_arrays, read_samples, samples_from_steps, write_samples
from onboard.landmarks.distance_correction import load_calibration
from onboard.errors import LeggedMclError
from onboard.landmarks.field import load_field
from onboard.runtime.driver import sensor_steps
from onboard.runtime.settings import build_driver, settings_from_header, with_overrides
from onboard.logs.log_format import LogReader
from tools.common import atomic_output, atomic_path, refuse_existing, warn_damage
from tools.help_format import HelpFormatter



def add_arguments(p):
    sub = p.add_subparsers(dest="calib_command", metavar="STEP")
    sub.required = True
    q = sub.add_parser("from-log", formatter_class=HelpFormatter, help="(measured, actual) samples from logs with ground truth")
    q.add_argument("logs", nargs="+", metavar="LOG")
    q.add_argument("--out", metavar="SAMPLES.csv", required=True)
    q.add_argument("--force", action="store_true", help="replace SAMPLES.csv if it exists")
    q.add_argument("--field", help="use this field instead of the logs'")
    q.set_defaults(step=from_log)
    q = sub.add_parser("collect", formatter_class=HelpFormatter, help="on the robot: measure a landmark at tape-measured distances, sample by sample")
    q.add_argument("--robot", metavar="URL", required=True, help="HAL backend giving camera data, e.g. sim://?x=-1")
    q.add_argument("--landmark", metavar="ID", required=True)
    q.add_argument("--out", metavar="SAMPLES.csv", required=True, help="appended to, one sample at a time")
    q.add_argument("--frames", type=int, default=30, help="sightings averaged per sample")
    q.add_argument("--field", help="field name or TOML (default: the paper's)")
    q.set_defaults(step=collect)
    q = sub.add_parser("fit", formatter_class=HelpFormatter, help="fit actual = a0 + a1 X + a2 X^2 + a3 X^3 to samples: one per landmark kind, "
                                   "and a shared one")
    q.add_argument("samples", metavar="SAMPLES.csv")
    q.add_argument("--degree", default="3", choices=("1", "2", "3", "auto"), help="or auto: by cross-validation")
    q.add_argument("--out", metavar="CAL.toml", required=True)
    q.add_argument("--robot", default="unknown", help="robot id recorded in the file")
    q.add_argument("--field", help="for samples whose rows do not record their landmark's kind (files written before "
                                   "the kind column): the field they were taken on (default: the paper's)")
    q.add_argument("--plot", metavar="FIT.png", help="samples, fit and residuals (needs the tools extra)")
    q.set_defaults(step=fit)
    q = sub.add_parser("check", formatter_class=HelpFormatter, help="does a calibration still hold on other samples?")
    q.add_argument("calibration", metavar="CAL.toml")
    q.add_argument("samples", metavar="SAMPLES.csv")
    q.add_argument("--tolerance-percent", type=float, default=5.0, metavar="PERCENT",
                   help="largest median error allowed in a 0.5 m band, in percent (default 5)")
    q.add_argument("--field", help="for samples whose rows do not record their landmark's kind: the field they were "
                                   "taken on (default: the paper's)")
    q.set_defaults(step=check)
    q = sub.add_parser("odometry", help="odometry scale factors and turn-per-metre coupling: from logs with truth "
                                        "(calib odometry LOG...), or on the robot (calib odometry collect --robot URL)",
                       formatter_class=HelpFormatter, epilog="on the robot, with a tape: legged-mcl calib odometry collect --help")
    q.add_argument("logs", nargs="+", metavar="LOG", help="logs with ground truth")
    q.add_argument("--out", metavar="ODOM.toml", required=True,
                   help="written; a calibration file that exists gets its [odometry] table (the rest is kept)")
    q.add_argument("--window", type=float, default=1.0, help="seconds of truth per fitted window")
    q.add_argument("--skip-after", type=float, default=6.0, help="seconds after a disturbance not used")
    q.add_argument("--robot", help=argparse.SUPPRESS)  # collect's: refused here with a pointer to it
    q.add_argument("--name", default="unknown", help="robot id recorded in the file")
    q.set_defaults(step=odometry)
    q = sub.add_parser(ODOMETRY_COLLECT, prog="legged-mcl calib odometry collect", formatter_class=HelpFormatter,
                       description="On the robot, with a tape and no truth: it walks straight, you measure how far "
                                   "it went; it turns in place, you measure how far past its start it ended "
                                   "(docs/calibration.md, section 5). q or Ctrl-D at any prompt quits, nothing written.")
    q.add_argument("--robot", metavar="URL", required=True, help="the HAL backend of the robot (it walks!)")
    q.add_argument("--out", metavar="ODOM.toml", required=True,
                   help="written; a calibration file that exists gets its [odometry] table (the rest is kept)")
    q.add_argument("--distance", type=float, default=1.0, help="metres to walk straight")
    q.add_argument("--turns", type=int, default=2, help="full turns in place")
    q.add_argument("--name", default="unknown", help="robot id recorded in the file")
    q.set_defaults(step=odometry_collect)
    q = sub.add_parser("noise", formatter_class=HelpFormatter, help="the filter's sensor and motion noise from logs with truth: a robot config "
                                     "fragment for --config")
    q.add_argument("logs", nargs="+", metavar="LOG", help="logs with ground truth (a simulator's, motion capture's)")
    q.add_argument("--out", metavar="NOISE.toml", required=True, help="the fragment (written only when the fit succeeds)")
    q.add_argument("--force", action="store_true", help="replace NOISE.toml if it exists")
    q.add_argument("--calibration", metavar="CAL.toml", help="correct raw distances with this first (default: the "
                                                           "logs' recorded calibration)")
    q.add_argument("--name", default="unknown", help="robot id recorded in the file")
    q.set_defaults(step=noise)
    q = sub.add_parser("colors", formatter_class=HelpFormatter, help="learn a colour table from labelled frames; confusion on held-out ones")
    q.add_argument("samples", nargs="*", metavar="LABELLED",
                   help="frames with labels: .npz with 'frame' (HxWx3 uint8 YCbCr), 'labels' (HxW indices), "
                        "'names' (the label names); or a PNG/PPM frame (--pixels ycbcr|rgb) beside its label "
                        "image FRAME.labels.png (8-bit indices into --names)")
    q.add_argument("--names", metavar="A,B,...", help="the label names of .labels.png images, by index")
    q.add_argument("--frame-pixels", choices=("ycbcr", "rgb"), default="ycbcr",
                   help="what a PNG frame's channels hold (default ycbcr, as Tekkotsu stores them)")
    q.add_argument("--from-sim", type=int, metavar="N", help="render N labelled frames with the simulator instead")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--holdout", type=float, default=0.3, help="share of the frames kept for the confusion report")
    q.add_argument("--margin", type=int, default=8, help="thresholds: grey levels added around each class's range")
    q.add_argument("--kind", choices=("lookup", "thresholds"), default="lookup",
                   help="a full 3-D lookup table (default) or one threshold box per class")
    q.add_argument("--bits", type=int, choices=(6, 7), default=7, help="lookup: bits per channel (7: 128^3, 2 MB)")
    q.add_argument("--pixels", metavar="PIXELS.csv", help="labelled pixels instead of frames: CSV y,cb,cr,class")
    q.add_argument("--import-runswift", metavar="FILE.cal", help="import a rUNSWift .cal table instead of learning")
    q.add_argument("--map", metavar="THEIRS=OURS,...", help="with --import-runswift: which of its classes, named how "
                                                            "(default: all, field-green as green)")
    q.add_argument("--out", metavar="TABLE.msgpack", required=True)
    q.add_argument("--force", action="store_true", help="replace TABLE.msgpack if it exists")
    q.set_defaults(step=colors)


ODOMETRY_COLLECT = "odometry-collect"  # `calib odometry collect`, parsed by its own parser


def canonical_argv(argv):
    """`calib odometry collect ...` -> `calib odometry-collect ...`: the two spellings of
    `calib odometry` (logs, or collect on the robot) each get their own options and help."""
    words = [a for a in argv if not a.startswith("-")]
    if words[:3] == ["calib", "odometry", "collect"]:
        i = argv.index("odometry")
        j = argv.index("collect", i)
        return argv[:i] + [ODOMETRY_COLLECT] + argv[i + 1:j] + argv[j + 1:]
    return argv


def run(args):
    return args.step(args)


def from_log(args):
    """Samples of every log, written once all are read: a bad log leaves an existing CSV as it was."""
    refuse_existing(args.out, args.force)
    fixed = load_field(args.field) if args.field else None
    samples = []
    for path in args.logs:
        records = LogReader(path)
        settings = with_overrides(settings_from_header(records.header, where=f"{path}: header"), field=fixed)
        if settings.kind != "landmarks":
            raise LeggedMclError(f"{path}: a laser robot's log: no landmark distances to calibrate")
        found = samples_from_steps(sensor_steps(build_driver(settings), records), settings.field)
        warn_damage(records)
        samples += found
        print(f"{path}: {len(found)} samples")
    with atomic_path(args.out, force=args.force) as tmp:  # an existing CSV is replaced only by a whole new one
        write_samples(tmp, samples)
    print(f"wrote {len(samples)} samples to {args.out}")


def _kinds(samples, field_name, path):
    """The landmark kind of each sample: the one its row records, else its landmark's on
    the field `field_name` (--field, default the paper's; loaded only when a row needs it);
    an unknown landmark names its row. Returns (kinds, the field consulted or None)."""
    import numpy as np

    out, field = [], None
    for row, sample in enumerate(samples, start=2):
        if sample.kind:
            out.append(sample.kind)
            continue
        field = field or load_field(field_name)
        i = field.index.get(sample.landmark)
        if i is None:
            raise CalibrationError(f"{path}: row {row}: landmark '{sample.landmark}' is not on field {field.name}, "
                                   "and the row does not say its kind (give the field the samples were taken on: "
                                   "--field)")
        out.append(field.landmarks[i].kind)
    return np.array(out), field


def fit(args):
    from onboard.landmarks.distance_correction import calibration_from_dict

    samples = read_samples(args.samples)
    measured, actual = as_arrays(samples)
    kinds, field = _kinds(samples, args.field, args.samples)
    try:
        cal, fits, skipped = fit_by_kind(measured, actual, kinds, degree=args.degree)
    except CalibrationError as e:
        raise CalibrationError(f"{args.samples}: {e}") from None
    statistics = {}
    for name, (poly, kept, degree, rms) in fits.items():
        mine = np.ones(measured.size, bool) if name == "shared" else kinds == name
        m, a = measured[mine][kept], actual[mine][kept]
        before, after = fit_statistics(poly, m, a)
        statistics[name] = {"samples": int(kept.sum()), "outliers": int((~kept).sum()), "degree": degree,
                            **{f"{k}_before": round(v, 6) for k, v in before.items()},
                            **{f"{k}_after": round(v, 6) for k, v in after.items()}}
        lo, hi = poly.valid_range
        label = "all kinds (the shared fallback)" if name == "shared" else f"kind {name}"
        auto = (" (5-fold cross-validation, held-out bias per 0.5 m band: "
                + ", ".join(f"{d}: {100 * r:.2f} %" for d, r in rms.items()) + ")") if rms else ""
        print(f"{label}: actual = {' + '.join(f'{c:.5g} X^{k}' for k, c in enumerate(poly.coefficients))}, degree "
              f"{degree}{auto}; valid for measured {lo:.2f}..{hi:.2f} m; {int(kept.sum())} samples, "
              f"{int((~kept).sum())} outliers left out")
        for key, st in (("before", before), ("after", after)):
            print(f"  {key:6s} RMS {100 * st['rms']:.1f} cm, max {100 * st['max_abs']:.1f} cm, "
                  f"max relative {100 * st['max_rel']:.1f} %")
    for kind, why in skipped.items():
        print(f"kind {kind}: no polynomial of its own ({why}): it takes the shared one")
    provenance = {"robot": args.robot, "date": datetime.date.today().isoformat(), "samples": len(samples),
                  "field": field.name if field is not None else "as the samples record", "source": str(args.samples), "kinds": sorted(k for k in fits if k != "shared")}
    tables = calibration_tables(cal, statistics, provenance)
    calibration_from_dict(tables, str(args.out))  # what every loader will check, before writing
    holds, rows, worst = judge(cal, measured, actual, kinds, 100.0)
    print_judged(rows, measured, actual)
    write_calibration_part(args.out, "distance", tables)
    if args.plot:
        shared, kept = fits["shared"][0], fits["shared"][1]
        plot_fit(args.plot, measured, actual, kept, shared)
        print(f"wrote {args.plot}")
    print(f"wrote {args.out}")


def print_judged(rows, measured, actual):
    """Per polynomial, per 0.5 m band of actual distance: n, median / max relative error before -> after
    (the samples `check` judges: inside the valid range, outliers left out), then the bands judged:
    each with MIN_BAND samples or more alone, thinner ones pooled with their neighbours (said)."""
    for name, poly, mine, inside, kept, bands, judged in rows:
        print(f"  {name}: {int(kept.sum())} samples judged ({int((inside & ~kept).sum())} outliers, "
              f"{int((mine & ~inside).sum())} outside the valid range); per band: n, median / max error raw -> corrected")
        pooled_in = {k: j for j in judged if len(j[4]) > 1 for k in j[4]}
        for k, ((lo, hi, n, med0, max0), (_, _, _, med1, max1)) in enumerate(
                zip(range_bins(measured[kept], actual[kept]), bands)):
            note = f"  (under {MIN_BAND}: judged in {pooled_in[k][0]:.1f}-{pooled_in[k][1]:.1f} m)" if k in pooled_in else ""
            print(f"    {lo:.1f}-{hi:.1f} m  {n:4d}  {100 * med0:+6.1f} % / {100 * max0:5.1f} %  ->  "
                  f"{100 * med1:+6.1f} % / {100 * max1:5.1f} %{note}")
        if judged:
            print("    judged: " + "; ".join(f"{lo:.1f}-{hi:.1f} m ({n} samples) {100 * med:+.1f} % +- {100 * se:.1f}"
                                         for lo, hi, n, med, _, se in judged))
        else:
            print(f"    not judged: {int(kept.sum())} samples (a polynomial is judged on {MIN_BAND} or more)")


def plot_fit(path, measured, actual, kept, cal):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise LeggedMclError("--plot needs matplotlib: pip install -e '.[tools]'") from None
    import numpy as np

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 6), sharex=True)
    x = np.linspace(cal.valid_range[0], cal.valid_range[1], 200)
    top.plot(measured[kept], actual[kept], ".", ms=3, label="samples")
    top.plot(measured[~kept], actual[~kept], "x", ms=4, label="outliers left out")
    top.plot(x, cal.correct(x)[0], "-", label="fit (eq. 11)")
    top.plot(x, x, ":", label="no correction")
    top.set_ylabel("actual (m)")
    top.legend()
    bottom.plot(measured[kept], 100 * (cal.correct(measured[kept])[0] - actual[kept]) / actual[kept], ".", ms=3)
    bottom.axhline(0, color="k", lw=0.5)
    bottom.set_xlabel("measured (m)")
    bottom.set_ylabel("residual (%)")
    try:
        fig.savefig(path, dpi=100, bbox_inches="tight")
    except OSError as e:
        raise LeggedMclError(f"{path}: cannot write: {e.strerror}") from None
    finally:
        plt.close(fig)


def check(args):
    """Exit 0 when the calibration holds on the samples, 1 when it does not."""
    if not 0 < args.tolerance_percent < 100:
        raise LeggedMclError(f"--tolerance-percent must be in (0, 100), got {args.tolerance_percent}")
    cal = load_calibration(args.calibration)
    samples = read_samples(args.samples)
    measured, actual = as_arrays(samples)
    kinds, _ = _kinds(samples, args.field, args.samples)
    holds, rows, worst = judge(cal, measured, actual, kinds, args.tolerance_percent)
    if not any(judged for *_, judged in rows):
        raise CalibrationError(f"{args.samples}: fewer than {MIN_BAND} samples inside the valid range of any of "
                               f"{args.calibration}'s polynomials: nothing to judge")
    print(f"{args.calibration} on {args.samples} (the same outlier rule and bands as `calib fit`):")
    print_judged(rows, measured, actual)
    thin = sum(1 for *_, judged in rows for j in judged if len(j[4]) > 1 for _ in j[4])
    unjudged = [name for name, *_, judged in rows if not judged]
    print(f"{'HOLDS' if holds else 'DOES NOT HOLD'}: worst judged band median error {worst:.1f} % "
          f"(tolerance {args.tolerance_percent:g} %; a band fails beyond it by over {CONFIDENCE:g} standard errors "
          f"of its median)"
          + (f"; {thin} band(s) with under {MIN_BAND} samples judged pooled with their neighbours" if thin else "")
          + (f"; not judged (too few samples): {', '.join(unjudged)}" if unjudged else ""))
    return 0 if holds else 1


def odometry(args):
    """Fit the odometry calibration from logs with truth; write its [odometry] table."""
    from calib.odometry import fit_logs, series_of

    if "collect" in args.logs:
        raise LeggedMclError("calib odometry collect: give it first, right after `odometry`: "
                             "legged-mcl calib odometry collect --robot URL --out ODOM.toml")
    if args.robot:
        raise LeggedMclError("--robot is for `calib odometry collect`; a fit reads logs with truth")
    if not 0.2 <= args.window <= 30 or args.skip_after < 0:
        raise LeggedMclError("--window must be in 0.2..30 s and --skip-after >= 0")
    series = []
    for path in args.logs:
        reader = LogReader(path)
        series.append(series_of(reader))
        warn_damage(reader)
        if not len(series[-1][0]):
            raise CalibrationError(f"{path}: no truth records: odometry is fitted against ground truth "
                                   "(a simulator's log, or one with motion capture)")
    fit, lag = fit_logs(series, args.window, args.skip_after)
    cal = fit.calibration
    for note in fit.notes:
        print(f"note: {note}")
    print(f"{fit.windows} windows of {args.window:g} s used, {fit.rejected} left out as outliers, {fit.skipped} "
          f"skipped (near a disturbance, or without odometry); command-to-motion lag {1000 * lag:.0f} ms")
    print(f"  per window: translation error RMS {100 * fit.translation_rms_before:.1f} cm -> "
          f"{100 * fit.translation_rms:.1f} cm, rotation {math.degrees(fit.rotation_rms_before):.2f} -> "
          f"{math.degrees(fit.rotation_rms):.2f} deg")
    statistics = {"windows": fit.windows, "outliers": fit.rejected, "skipped": fit.skipped, "lag_s": lag,
                  "translation_rms_before": round(fit.translation_rms_before, 6),
                  "translation_rms_after": round(fit.translation_rms, 6),
                  "rotation_rms_before": round(fit.rotation_rms_before, 6),
                  "rotation_rms_after": round(fit.rotation_rms, 6)}
    source = ", ".join(args.logs)
    _write_odometry(args, cal, statistics, source)


def odometry_collect(args):
    """`calib odometry collect`: measure the odometry calibration on the robot with a tape."""
    from calib.odometry_collect import Quit, collect_odometry
    from hal.registry import open_backend

    backend = open_backend(args.robot, field=load_field())
    try:
        cal, statistics = collect_odometry(backend, args.distance, args.turns)
    except Quit as e:
        print(f"calib odometry collect: {e}", file=sys.stderr)
        return 1
    finally:
        backend.walk(0.0, 0.0, 0.0)
        backend.close()
    _write_odometry(args, cal, statistics, f"collect on {args.robot}")
    return 0


def _write_odometry(args, cal, statistics, source):
    print(f"forward_scale {cal.forward_scale:.4f}, sideways_scale {cal.sideways_scale:.4f}, turn_scale "
          f"{cal.turn_scale:.4f}, turn_per_metre {cal.turn_per_metre:+.4f} rad/m")
    from onboard.runtime.odometry_calibration import odometry_from_dict

    odometry_from_dict(cal.to_dict(), str(args.out))  # what every loader will check, before writing
    provenance = {"robot": args.name, "date": datetime.date.today().isoformat(), "source": source}
    write_calibration_part(args.out, "odometry", {"odometry": cal.to_dict(), "statistics": {"odometry": statistics},
                                                  "provenance": {"odometry": provenance}})


def write_calibration_part(path, part, tables):
    """Write one part of a calibration file, keeping the other part of a file that exists:
    "odometry" owns [odometry], [statistics.odometry] and [provenance.odometry]; "distance"
    everything else ([calibration], its statistics and provenance). Replaced atomically."""
    import os

    from onboard.tomlconf import dumps, read_toml

    old = read_toml(path) if os.path.exists(path) else {}
    kept = _odometry_part(old) if part == "distance" else _distance_part(old)
    merged = dict(kept)
    for k, v in tables.items():  # statistics and provenance: both parts have a table in them
        merged[k] = {**kept[k], **v} if isinstance(v, dict) and k in kept else v
    with atomic_output(path, "w", force=True) as f:
        f.write(dumps(merged))
    if part == "odometry":
        print(f"added [odometry] to {path} (its other tables kept)" if kept else f"wrote {path}")
    else:
        print(f"wrote {path}" + (" (its odometry tables kept)" if kept else ""))


def _odometry_part(data):
    out = {"odometry": data["odometry"]} if "odometry" in data else {}
    for k in ("statistics", "provenance"):
        if isinstance(data.get(k), dict) and "odometry" in data[k]:
            out[k] = {"odometry": data[k]["odometry"]}
    return out


def _distance_part(data):
    return {k: ({kk: vv for kk, vv in v.items() if kk != "odometry"} if k in ("statistics", "provenance") else v)
            for k, v in data.items() if k != "odometry"}


NEAREST_SAMPLE = 0.3  # m: the nearest distance `collect` asks for
COLLECT_RATE = 30.0  # Hz: how often `collect` polls a robot for frames


def _existing(path):
    """The samples already in `path` (none when it does not exist yet)."""
    import os

    return read_samples(path) if os.path.exists(path) else []


def _coverage(bands, actual):
    """One line: how many 0.5 m bands hold a sample, and which do not yet."""
    actual = np.asarray(actual, float)
    missing = [f"{lo:.1f}-{lo + BAND:.1f}" for lo in bands if not ((actual >= lo) & (actual < lo + BAND)).any()]
    if not missing:
        return f"every band from {bands[0]:.1f} m to {bands[-1] + BAND:.1f} m has a sample"
    return f"{len(bands) - len(missing)} of {len(bands)} bands covered; still to take (m): {', '.join(missing)}"


def collect(args):
    from calib.collect import measure
    from calib.samples import Sample
    from hal.registry import open_backend
    from onboard.vision.detector import CameraReader

    if args.frames < 3:
        raise LeggedMclError(f"--frames must be >= 3, got {args.frames}")
    field = load_field(args.field)
    if args.landmark not in field.index:
        raise LeggedMclError(f"unknown landmark '{args.landmark}' (known: {', '.join(map(str, field.index))})")
    backend = open_backend(args.robot, field=field)
    camera = CameraReader(field)
    simulated = backend.header.get("source") == "sim"  # it steps once per poll; a robot's frames come in real time
    pace = (lambda: None) if simulated else (lambda: time.sleep(1.0 / COLLECT_RATE))
    taken = []
    lm = field.landmarks[field.index[args.landmark]]
    far = max(math.hypot(lm.x - cx, lm.y - cy) for cx in field.carpet[:2] for cy in field.carpet[2:])
    bands = np.arange(NEAREST_SAMPLE, far, BAND)  # the range to cover: 0.3 m to the far end of the field
    earlier = [s for s in _existing(args.out) if s.landmark == str(args.landmark)]
    print(f"collecting {args.landmark} ({lm.kind}): place the robot, type the tape-measured distance in metres "
          f"(u: undo the last sample, q: quit); cover {NEAREST_SAMPLE:g} m to {far:.1f} m, the far end of the "
          f"field, at a few bearings", flush=True)
    try:
        while True:
            try:
                line = input("actual distance (m)> ").strip()
            except EOFError:
                break
            if line in ("q", "quit"):
                break
            if line in ("u", "undo"):
                if not taken:
                    print("nothing to undo")
                    continue
                taken.pop()
                kept = [s for s in read_samples(args.out)][:-1]
                write_samples(args.out, kept)
                print(f"undone; {len(taken)} samples this session")
                continue
            try:
                actual = float(line)
                if not 0 < actual < 20:
                    raise ValueError
            except ValueError:
                print(f"not a distance: {line!r} (metres, e.g. 1.5; u undo; q quit)")
                continue
            if not NEAREST_SAMPLE <= actual <= far + BAND:
                print(f"{actual:g} m is outside {NEAREST_SAMPLE:g}..{far:.1f} m (this landmark on this field): "
                      "not taken")
                continue
            m = measure(backend, args.landmark, camera, frames=args.frames, pace=pace)
            if m is None:
                print(f"{args.landmark} is not in view (seen in too few frames): turn the robot towards it")
                continue
            sample = Sample(str(args.landmark), m.distance, actual, m.bearing, m.count, m.spread, time.time(), lm.kind)
            write_samples(args.out, [sample], append=True)  # on disk before the next prompt
            taken.append(sample)
            print(f"measured {m.distance:.3f} m (spread {100 * m.spread:.1f} cm over {m.count} frames) for actual "
                  f"{actual:.3f} m: {100 * (m.distance / actual - 1):+.1f} %; {len(taken)} samples this session",
                  flush=True)
            print(_coverage(bands, [s.actual for s in earlier + taken]), flush=True)
    finally:
        backend.close()
    print(f"{len(taken)} samples appended to {args.out}")
    return 0


def _labelled(path, args):
    """(frame, labels, names) of a labelled .npz, or of a PNG/PPM frame and its FRAME.labels.png."""
    if str(path).endswith(".npz"):
        return _labelled_npz(path)
    from tools.frames import read_frame

    if not args.names:
        raise LeggedMclError(f"{path}: a PNG/PPM frame's labels need --names (the label names by index)")
    names = [n.strip() for n in args.names.split(",")]
    frame = read_frame(path, args.frame_pixels)
    label_path = f"{os.path.splitext(path)[0]}.labels.png"
    try:
        from PIL import Image

        with Image.open(label_path) as im:
            labels = np.asarray(im if im.mode in ("L", "P") else im.convert("L"))
    except (OSError, ValueError) as e:
        raise LeggedMclError(f"{label_path}: cannot read the label image of {path}: {e}") from None
    if labels.shape != frame.shape[:2]:
        raise LeggedMclError(f"{label_path}: {labels.shape[1]}x{labels.shape[0]}, its frame is "
                             f"{frame.shape[1]}x{frame.shape[0]}")
    if labels.max(initial=0) >= len(names):
        raise LeggedMclError(f"{label_path}: label {int(labels.max())}, but --names lists {len(names)}")
    return frame, labels.astype(np.int64), names


def _labelled_npz(path):
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            frame, labels, names = z["frame"], z["labels"], [str(n) for n in z["names"]]
    except (OSError, ValueError, KeyError) as e:
        raise LeggedMclError(f"{path}: not a labelled frame (.npz with frame, labels, names): {e}") from None
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3 or labels.shape != frame.shape[:2]:
        raise LeggedMclError(f"{path}: 'frame' must be HxWx3 uint8 and 'labels' HxW, got {frame.shape} and {labels.shape}")
    return frame, labels, names


def _save_table(table, path, force=False):
    with atomic_output(path, "wb", force=force) as f:
        f.write(table.to_bytes())


def _colors_from_pixels_or_cal(args):
    """`calib colors --import-runswift FILE.cal` or `--pixels PIXELS.csv`."""
    from calib.colours import ColourSamplesError, learn_lookup, load_runswift

    try:
        if args.import_runswift:
            table = load_runswift(args.import_runswift, args.map)
            source = f"imported {args.import_runswift}"
        else:
            if args.map:
                raise LeggedMclError("--map is for --import-runswift")
            pixels, labels, names = read_labelled_pixels(args.pixels)
            table = learn_lookup(pixels, labels, names, bits=args.bits)
            source = f"learned from {len(labels)} pixels of {args.pixels}"
    except ColourSamplesError as e:
        raise LeggedMclError(str(e)) from None
    _save_table(table, args.out, args.force)
    counts = np.bincount(table.lut.reshape(-1), minlength=len(table.classes))
    print(f"wrote {args.out}: a {1 << table.bits}^3 lookup table ({table.lut.size / 2**20:.1f} MB in memory), "
          f"{source}; cells per class: " + ", ".join(f"{n} {c}" for n, c in zip(table.classes, counts)))
    return 0


def read_labelled_pixels(path):
    """(pixels (N, 3) YCbCr, labels (N,), names) of a CSV with columns y, cb, cr, class (a name)."""
    import csv
    import io

    from onboard.safe_files import read_regular

    try:
        text = read_regular(path, 512 * 1024 * 1024, text=True)
    except UnicodeDecodeError:
        raise LeggedMclError(f"{path}: not a labelled-pixel CSV (binary)") from None
    except OSError as e:
        raise LeggedMclError(f"{path}: cannot read: {e.strerror or e}") from None
    rows = csv.reader(io.StringIO(text))
    header = [h.strip().lower() for h in next(rows, [])]
    if header[:4] != ["y", "cb", "cr", "class"]:
        raise LeggedMclError(f"{path}: first row must be the header y,cb,cr,class")
    pixels, labels, names = [], [], []
    for n, row in enumerate(rows, start=2):
        if not row:
            continue
        try:
            values = [int(v) for v in row[:3]]
            if len(row) < 4 or not all(0 <= v <= 255 for v in values) or not row[3].strip():
                raise ValueError
        except ValueError:
            raise LeggedMclError(f"{path}: row {n}: expected y,cb,cr (0..255) and a class name") from None
        name = row[3].strip()
        if name not in names:
            names.append(name)
        pixels.append(values)
        labels.append(names.index(name))
    if not labels:
        raise LeggedMclError(f"{path}: no pixels")
    return np.array(pixels, np.uint8), np.array(labels), names


def colors(args):
    import math

    import numpy as np

    from calib.colours import ColourSamplesError, confusion, frame_pixels, learn_lookup, learn_table

    refuse_existing(args.out, args.force)  # before the learning, not after it
    sources = sum(x is not None and x != [] for x in (args.from_sim, args.samples or None, args.pixels,
                                                          args.import_runswift))
    if sources != 1:
        raise LeggedMclError("give one of: labelled .npz frames, --from-sim N, --pixels CSV, --import-runswift FILE")
    if args.import_runswift or args.pixels:
        return _colors_from_pixels_or_cal(args)
    if not 0 < args.holdout < 1:
        raise LeggedMclError(f"--holdout must be in (0, 1), got {args.holdout}")
    if args.from_sim is not None:
        from hal.sim.render import LABELS, Renderer

        if args.from_sim < 2:
            raise LeggedMclError("--from-sim needs at least 2 frames")
        field, rng = load_field(), np.random.default_rng(args.seed)
        renderer, names, samples = Renderer(field), list(LABELS), []
        for _ in range(args.from_sim):
            pose = (rng.uniform(-2.0, 2.0), rng.uniform(-1.3, 1.3), rng.uniform(-math.pi, math.pi))
            samples.append(renderer.frame_and_labels(pose, float(rng.uniform(-1.3, 1.3)), 0.0, rng))
    else:
        loaded = [_labelled(p, args) for p in args.samples]
        names = loaded[0][2]
        if any(n != names for _, _, n in loaded):
            raise LeggedMclError("all labelled frames must use the same label names")
        samples = [(f, lab) for f, lab, _ in loaded]
    n_test = max(1, int(round(args.holdout * len(samples))))
    train, test = samples[:-n_test], samples[-n_test:]
    if not train:
        raise LeggedMclError("no frames left to train on (fewer frames than the holdout needs)")
    try:
        if args.kind == "thresholds":
            table = learn_table(train, names, margin=args.margin)
        else:
            table = learn_lookup(*frame_pixels(train, names), names, bits=args.bits)
    except ColourSamplesError as e:
        raise LeggedMclError(str(e)) from None
    _save_table(table, args.out, args.force)
    print(f"wrote {args.out}: classes {', '.join(table.classes[1:])} from {len(train)} frames; "
          f"confusion on {len(test)} held-out frames (interior pixels):")
    for true, row in confusion(table, test, names).items():
        total = sum(row.values())
        right = row.get(true, 0) if true in table.classes else row.get("unknown", 0)
        top = ", ".join(f"{k} {v / total:.1%}" for k, v in sorted(row.items(), key=lambda kv: -kv[1])[:3])
        print(f"  {true:>8}: {right / total:6.1%} right ({top})")
    return 0


def noise(args):
    """Fit the sensor and motion noise (calib.noise) and write a robot config fragment: the noise,
    the parameters that follow from it (docs/calibration.md, "Noise"), statistics and provenance."""
    from calib.noise import (MotionWindows, Residuals, correlation_time, fit_motion, fit_with_outliers,
                             motion_windows, observation_residuals, odometry_lag)
    from calib.odometry import series_of
    from onboard.landmarks.config import METRIC, RAW
    from onboard.landmarks.sensor_model import BEARING_SPAN, LOG_DISTANCE_SPAN

    refuse_existing(args.out, args.force)  # before the fit, not after it
    given = load_calibration(args.calibration) if args.calibration else None
    residuals, series, kinds, uncorrected = Residuals(), [], set(), []
    for k, path in enumerate(args.logs):
        reader = LogReader(path)
        # one particle: the filter is not what is measured, only the frames vision reads and their truth
        s = with_overrides(settings_from_header(reader.header, where=f"{path}: header"), particles=1)
        if s.kind != "landmarks":
            raise LeggedMclError(f"{path}: a laser robot's log: no landmark sightings to fit a sensor's noise from")
        distances = s.filter_config().sensor.distances
        kinds.add(distances)
        cal = None if distances == METRIC else (given or (None if s.calibration.is_identity else s.calibration))
        if distances == RAW and cal is None:
            uncorrected.append(path)
        before = len(residuals.bearing)
        observation_residuals(sensor_steps(build_driver(s), reader), s.field, cal, residuals, k)
        warn_damage(reader)
        series.append(series_of(LogReader(path)))
        print(f"{path}: {len(residuals.bearing) - before} sightings with truth, {len(series[-1][1])} odometry records")
    if len(kinds) > 1:
        raise LeggedMclError("the logs' distances differ (some raw, some metric): fit each kind of robot on its own")
    for path in uncorrected:
        print(f"note: {path}: raw distances and no calibration: the distance noise is of uncorrected distances "
              "(give --calibration)")
    if len(residuals.bearing) < MIN_SIGHTINGS:
        raise CalibrationError(f"only {len(residuals.bearing)} sightings with truth (need {MIN_SIGHTINGS}): "
                               "logs with landmark sightings and truth at their frames")
    bearing, b_inlier = fit_with_outliers(residuals.bearing, BEARING_SPAN)
    d = np.array(residuals.distance)
    ranged = np.isfinite(d)
    if ranged.sum() < MIN_SIGHTINGS:
        raise CalibrationError(f"only {int(ranged.sum())} sightings with a distance (need {MIN_SIGHTINGS})")
    distance, d_in = fit_with_outliers(d[ranged], LOG_DISTANCE_SPAN)
    d_inlier = np.zeros(len(d))
    d_inlier[ranged] = d_in
    tau_b, step_b, rho_b = correlation_time(residuals.t, residuals.landmark, residuals.log, residuals.bearing,
                                            b_inlier, bearing)
    tau_d, step_d, rho_d = correlation_time(residuals.t, residuals.landmark, residuals.log, d, d_inlier, distance)
    lag, lag_rho = odometry_lag(series)
    windows = MotionWindows()
    for s in series:
        motion_windows(s, out=windows, lag=lag)
    motion = fit_motion(windows)
    fragment = noise_fragment(bearing, distance, tau_b, tau_d, motion.noise, kinds.pop(), lag)
    m = motion.noise
    print(f"bearing: sigma {bearing.sigma:.4f} rad, mean {bearing.mean:+.4f} rad, outliers {100 * bearing.outlier_rate:.2f} %"
          f" ({bearing.n} sightings); consecutive readings correlated {rho_b:.2f} at {step_b:.2f} s: "
          f"correlation time {tau_b:.2f} s")
    print(f"distance: sigma {100 * distance.sigma:.2f} %, mean {100 * distance.mean:+.2f} %, outliers "
          f"{100 * distance.outlier_rate:.2f} % ({distance.n} sightings); correlated {rho_d:.2f} at {step_d:.2f} s: "
          f"correlation time {tau_d:.2f} s")
    print(f"odometry lag {1000 * lag:.0f} ms (the reported turn rate matches the true one best then: correlation "
          f"{lag_rho:.3f})")
    print(f"motion ({motion.windows} windows, {motion.outliers} left out): translation {m.trans_per_metre:.4f} m/sqrt(m), "
          f"{m.trans_per_radian:.4f} m/sqrt(rad), {m.trans_per_second:.4f} m/sqrt(s); rotation {m.rot_per_radian:.4f} "
          f"rad/sqrt(rad), {m.rot_per_metre:.4f} rad/sqrt(m), {m.rot_per_second:.4f} rad/sqrt(s)")
    print("  windows inside their 95 % ellipsoid: " + ", ".join(f"{v:g} s {100 * c:.0f} %"
                                                               for v, c in motion.covered.items()))
    statistics = {"sightings": bearing.n, "ranged_sightings": distance.n,
                  "bearing_sigma": round(bearing.sigma, 6), "bearing_mean": round(bearing.mean, 6),
                  "bearing_outlier_rate": round(bearing.outlier_rate, 6), "bearing_correlation": round(rho_b, 4)
                  if math.isfinite(rho_b) else -1.0,
                  "distance_sigma": round(distance.sigma, 6), "distance_mean": round(distance.mean, 6),
                  "distance_outlier_rate": round(distance.outlier_rate, 6), "distance_correlation": round(rho_d, 4)
                  if math.isfinite(rho_d) else -1.0, "reading_interval_s": round(step_b, 4) if math.isfinite(step_b)
                  else -1.0, "odometry_lag_correlation": round(lag_rho, 4) if math.isfinite(lag_rho) else -1.0,
                  "motion_windows": motion.windows, "motion_outliers": motion.outliers,
                  "motion_covered": {f"{v:g}s": round(c, 4) for v, c in motion.covered.items()}}
    provenance = {"robot": args.name, "date": datetime.date.today().isoformat(), "source": ", ".join(args.logs),
                  "command": "legged-mcl calib noise"}
    fragment.update(statistics={"noise": statistics}, provenance={"noise": provenance})
    write_fragment(args.out, fragment, args.force)


MIN_SIGHTINGS = 30


def noise_fragment(bearing, distance, tau_b, tau_d, motion, distances, lag):
    """The robot config tables for the fitted noise: [filter.sensor] and [filter.motion] as fitted,
    and what follows from a calibrated model (docs/calibration.md, "Noise"): importance weighting
    for eq. 6's capped step, the paper's fit threshold and trickle of reseeding off (the agreement
    rule remains), candidates jittered by the fitted noise, and the landmark history kept only
    while the odometry since an observation is surer than the observation itself."""
    from dataclasses import asdict

    from onboard.landmarks.config import HistoryConfig
    from onboard.landmarks.sensor_model import sharpness_of

    sb, sd = bearing.total_sigma, distance.total_sigma
    h = HistoryConfig()
    # the heading error the odometry adds since an observation was made, against the bearing's own sigma
    limit = lambda default, density: min(default, (sb / density) ** 2) if density > 0 else default  # noqa: E731
    history = {"max_age": limit(h.max_age, motion.rot_per_second), "max_travel": limit(h.max_travel, motion.rot_per_metre),
               "max_turn": limit(h.max_turn, motion.rot_per_radian)}
    return {"filter": {"weighting": "importance", "odometry_lag": lag,
                       "sensor": {"bearing_sharpness": sharpness_of(sb), "distance_sigma": sd,
                                  "outlier_rate": max(bearing.outlier_rate, distance.outlier_rate),
                                  "bearing_correlation_time": tau_b, "distance_correlation_time": tau_d,
                                  "distances": distances},
                       "motion": asdict(motion),
                       "reseed": {"fit_threshold": 0.0, "min_fraction": 0.0, "bearing_sigma": sb, "distance_sigma": sd},
                       "landmark_history": history}}


FRAGMENT_COMMENT = """legged-mcl robot config fragment: the noise `legged-mcl calib noise` fitted (docs/calibration.md, "Noise").
Give it with --config, or copy its tables into the robot's TOML. [filter.sensor]: bearing_sharpness is eq. 4's
50 for the fitted bearing sigma (pi^2 / (2 sigma^2)); distance_sigma relative. The rest follows from a calibrated
model: importance weighting (eq. 6's capped step would throw most of a sharp sensor's evidence away), the
odometry's lag behind the motion it reports (where the reported turn rate matches the truth's best), the paper's
fit threshold and constant reseeding off, candidates jittered by the fitted noise, the landmark history's limits
where the odometry's heading noise reaches the bearing's. [statistics] and [provenance] are for people."""


def write_fragment(path, tables, force=False):
    """The fragment, checked as --config will read it, then put at `path`."""
    from onboard.runtime.config import load_robot_config
    from onboard.tomlconf import dumps

    with atomic_path(path, force=force) as tmp:
        with open(tmp, "w") as f:
            f.write(dumps(tables, comment=FRAGMENT_COMMENT))
        load_robot_config(tmp)  # a fragment --config refuses is never written
    print(f"wrote {path}")
