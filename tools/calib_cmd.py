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
