"""Distance calibration (eq. 11): samples from logs with ground truth, and a
least-squares polynomial fit written as a calibration file."""

import datetime

from calib.fit import calibration_toml, fit_polynomial, fit_statistics
from calib.samples import as_arrays, read_samples, samples_from_records, write_samples
from onboard.errors import LeggedMclError
from onboard.field import load_field
from onboard.log_replay import field_from_header
from onboard.logformat import read_log

HELP = "distance calibration: samples from logs, polynomial fit"


def add_arguments(p):
    sub = p.add_subparsers(dest="calib_command", metavar="STEP")
    sub.required = True
    q = sub.add_parser("from-log", help="(measured, actual) samples from logs with ground truth")
    q.add_argument("logs", nargs="+", metavar="LOG")
    q.add_argument("--out", metavar="SAMPLES.csv", required=True)
    q.add_argument("--field", help="use this field instead of the logs'")
    q.set_defaults(step=from_log)
    q = sub.add_parser("fit", help="fit actual = a0 + a1 X + a2 X^2 + a3 X^3 to samples")
    q.add_argument("samples", metavar="SAMPLES.csv")
    q.add_argument("--degree", type=int, default=3, choices=(1, 2, 3))
    q.add_argument("--out", metavar="CAL.toml", required=True)
    q.add_argument("--robot", default="unknown", help="robot id recorded in the file")
    q.set_defaults(step=fit)
    q = sub.add_parser("colors", help="learn a colour table from labelled frames; confusion on held-out ones")
    q.add_argument("samples", nargs="*", metavar="LABELLED.npz",
                   help="frames with labels: .npz with 'frame' (HxWx3 uint8 YCbCr), 'labels' (HxW indices), "
                        "'names' (the label names)")
    q.add_argument("--from-sim", type=int, metavar="N", help="render N labelled frames with the simulator instead")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--holdout", type=float, default=0.3, help="share of the frames kept for the confusion report")
    q.add_argument("--margin", type=int, default=8, help="grey levels added around each class's range")
    q.add_argument("--out", metavar="TABLE.msgpack", required=True)
    q.set_defaults(step=colors)


def run(args):
    return args.step(args)


def from_log(args):
    fixed = load_field(args.field) if args.field else None
    total = 0
    for k, path in enumerate(args.logs):
        records = read_log(path)
        header = next(records)
        field = fixed or field_from_header(header, where=f"{path}: header")
        samples = samples_from_records(records, field)
        write_samples(args.out, samples, append=k > 0)
        total += len(samples)
        print(f"{path}: {len(samples)} samples")
    print(f"wrote {total} samples to {args.out}")


def fit(args):
    samples = read_samples(args.samples)
    measured, actual = as_arrays(samples)
    cal, kept = fit_polynomial(measured, actual, degree=args.degree)
    lo, hi = cal.valid_range
    before, after = fit_statistics(cal, measured[kept], actual[kept])
    provenance = {"robot": args.robot, "date": datetime.date.today().isoformat(), "samples": len(samples),
                  "outliers": int((~kept).sum()), "degree": args.degree, "source": args.samples}
    try:
        with open(args.out, "w") as f:
            f.write(calibration_toml(cal, int(kept.sum()), before, after, provenance))
    except OSError as e:
        raise LeggedMclError(f"{args.out}: cannot write: {e.strerror}") from None
    print(f"actual = {' + '.join(f'{c:.5g} X^{k}' for k, c in enumerate(cal.coefficients))}  "
          f"(valid for measured {lo:.2f}..{hi:.2f} m; {int(kept.sum())} samples, {int((~kept).sum())} outliers left out)")
    for name, s in (("before", before), ("after", after)):
        print(f"  {name:6s} RMS {100 * s['rms']:.1f} cm, max {100 * s['max_abs']:.1f} cm, max relative {100 * s['max_rel']:.1f} %")
    print(f"wrote {args.out}")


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


def colors(args):
    import math

    import numpy as np

    from calib.colours import ColourSamplesError, confusion, learn_table

    if (args.from_sim is None) == (not args.samples):
        raise LeggedMclError("give labelled .npz frames or --from-sim N (one of the two)")
    if not 0 < args.holdout < 1:
        raise LeggedMclError(f"--holdout must be in (0, 1), got {args.holdout}")
    if args.from_sim is not None:
        from hal.render import LABELS, Renderer

        if args.from_sim < 2:
            raise LeggedMclError("--from-sim needs at least 2 frames")
        field, rng = load_field(), np.random.default_rng(args.seed)
        renderer, names, samples = Renderer(field), list(LABELS), []
        for _ in range(args.from_sim):
            pose = (rng.uniform(-2.0, 2.0), rng.uniform(-1.3, 1.3), rng.uniform(-math.pi, math.pi))
            samples.append(renderer.frame_and_labels(pose, float(rng.uniform(-1.3, 1.3)), 0.0, rng))
    else:
        loaded = [_labelled_npz(p) for p in args.samples]
        names = loaded[0][2]
        if any(n != names for _, _, n in loaded):
            raise LeggedMclError("all labelled frames must use the same label names")
        samples = [(f, lab) for f, lab, _ in loaded]
    n_test = max(1, int(round(args.holdout * len(samples))))
    train, test = samples[:-n_test], samples[-n_test:]
    if not train:
        raise LeggedMclError("no frames left to train on (fewer frames than the holdout needs)")
    try:
        table = learn_table(train, names, margin=args.margin)
    except ColourSamplesError as e:
        raise LeggedMclError(str(e)) from None
    try:
        table.save(args.out)
    except OSError as e:
        raise LeggedMclError(f"{args.out}: cannot write: {e.strerror}") from None
    print(f"wrote {args.out}: classes {', '.join(table.classes[1:])} from {len(train)} frames; "
          f"confusion on {len(test)} held-out frames (interior pixels):")
    for true, row in confusion(table, test, names).items():
        total = sum(row.values())
        right = row.get(true, 0) if true in table.classes else row.get("unknown", 0)
        top = ", ".join(f"{k} {v / total:.1%}" for k, v in sorted(row.items(), key=lambda kv: -kv[1])[:3])
        print(f"  {true:>8}: {right / total:6.1%} right ({top})")
    return 0
