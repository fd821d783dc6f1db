"""(measured, actual) distance samples: derived from logs with ground truth,
and stored as CSV.

CSV columns: landmark, measured, actual, bearing, count, spread, time
(m, m, rad, frames averaged, m, s), kind. A sample from a log is one frame
(count 1, spread 0). `kind` is the landmark's kind on the field the sample was
taken on (beacon, goal...: what `fit` fits a polynomial per), so that the
samples carry what the fit needs whatever field they came from (a log's inline
one); a file without the column (written before it) takes the kinds from
`--field`.
"""

import csv
import io
import math
from dataclasses import dataclass

import numpy as np

from onboard.errors import LeggedMclError
from onboard.safe_files import read_regular
from onboard.vision.detector import CameraReader

MAX_SAMPLES_BYTES = 256 * 1024 * 1024  # a day of single-frame samples is a few MB
COLUMNS = ("landmark", "measured", "actual", "bearing", "count", "spread", "time")  # required
KIND = "kind"  # the optional last column


class SamplesError(LeggedMclError):
    """A samples CSV is missing, malformed or has a bad row."""


@dataclass(frozen=True)
class Sample:
    landmark: str
    measured: float
    actual: float
    bearing: float
    count: int = 1
    spread: float = 0.0
    time: float = 0.0
    kind: str = ""  # the landmark's kind; "" when the file did not say


def samples_from_steps(steps, field):
    """One Sample per observation with a distance, paired with the true distance
    from the step's truth pose to the landmark it names. The steps are a
    log's camera frames through the runtime's driver (onboard.runtime.driver),
    so frames are seen by vision as the robot saw them."""
    return [s for step in steps for s in _samples(step.t, step.truth, step.observations, field)]


def samples_from_records(records, field):
    """The same from a simulator's records, without a filter: camera frames go
    through vision (the simulator's colour table); the truth is the latest before
    each frame."""
    truth, out = None, []
    camera = CameraReader(field)
    for rec in records:
        if rec["type"] == "truth":
            truth = (rec["x"], rec["y"])
        elif truth is not None:
            out.extend(_samples(rec["t"], truth, camera.observations(rec) or (), field))
    return out


def _samples(t, truth, observations, field):
    """The Samples of one frame's observations against the truth (x, y, ...) at its time."""
    if truth is None:
        return []
    out = []
    for o in observations:
        i = field.index.get(o.get("landmark"))
        if i is None or o.get("distance") is None:
            continue
        lm = field.landmarks[i]
        out.append(Sample(lm.id, float(o["distance"]), math.hypot(lm.x - truth[0], lm.y - truth[1]),
                          float(o["bearing"]), 1, 0.0, float(t), lm.kind))
    return out


def as_arrays(samples):
    """(measured, actual) arrays of a list of Samples."""
    return np.array([s.measured for s in samples], float), np.array([s.actual for s in samples], float)


def write_samples(path, samples, append=False):
    """Write (or append, header only for a new file) samples as CSV. Appended rows
    follow the file's header: without a kind column when it has none."""
    new, with_kind = not append, True
    try:
        if append:
            try:
                with open(path, newline="") as f:
                    first = f.readline()
                new = first == ""
                with_kind = new or KIND in [h.strip() for h in first.split(",")]
            except FileNotFoundError:
                new = True
        with open(path, "a" if append else "w", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(COLUMNS + (KIND,))
            for s in samples:
                w.writerow([s.landmark, f"{s.measured:.6f}", f"{s.actual:.6f}", f"{s.bearing:.6f}", s.count,
                            f"{s.spread:.6f}", f"{s.time:.3f}"] + ([s.kind] if with_kind else []))
    except OSError as e:
        raise SamplesError(f"{path}: cannot write: {e.strerror}") from None


def read_samples(path):
    """Read a samples CSV; SamplesError names the row and column at fault."""
    try:
        text = read_regular(path, MAX_SAMPLES_BYTES, text=True)
    except UnicodeDecodeError:
        raise SamplesError(f"{path}: not a samples CSV (binary, not text: a log? `legged-mcl calib from-log LOG "
                           "--out SAMPLES.csv` makes samples from it)") from None
    except OSError as e:
        raise SamplesError(f"{path}: cannot open: {e.strerror or e}") from None
    with io.StringIO(text, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or [h.strip() for h in header[: len(COLUMNS)]] != list(COLUMNS):
            raise SamplesError(f"{path}: first row must be the header {','.join(COLUMNS)}")
        with_kind = len(header) > len(COLUMNS) and header[len(COLUMNS)].strip() == KIND
        width = len(COLUMNS) + with_kind
        out = []
        for row_no, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) < width:
                raise SamplesError(f"{path}: row {row_no}: expected {width} columns, got {len(row)}")
            values = {}
            for name, cell, kind in zip(COLUMNS, row, (str, float, float, float, int, float, float)):
                try:
                    values[name] = kind(cell)
                except ValueError:
                    raise SamplesError(f"{path}: row {row_no}: column '{name}': not a number: {cell!r}") from None
                if kind is float and not math.isfinite(values[name]):
                    raise SamplesError(f"{path}: row {row_no}: column '{name}': not finite")
            if with_kind:
                values[KIND] = row[len(COLUMNS)].strip()
            out.append(Sample(**values))
    return out
