"""The UTIAS Multi-Robot Cooperative Localization and Mapping dataset (MRCLAM;
Leung, Halpern, Barfoot and Liu, IJRR 2011) as range-bearing data (off-board).

A dataset folder holds, as it ships (`.dat`) or gzipped (`.dat.gz`), text files
of whitespace-separated numbers with `#` comment lines:
- `Barcodes.dat`: subject, barcode (subjects 1-5 are the robots, 6-20 the landmarks);
- `Landmark_Groundtruth.dat`: subject, x, y (m), and their standard deviations (Vicon);
- `RobotN_Odometry.dat`: time (s), commanded forward velocity (m/s), angular velocity (rad/s);
- `RobotN_Measurement.dat`: time, barcode, range (m), bearing (rad, CCW from the heading);
- `RobotN_Groundtruth.dat`: time, x, y, heading (Vicon).
Landmarks keep their subject numbers as ids. A sighting's barcode is mapped to
its subject through `Barcodes.dat`; sightings of the other robots, and of
barcodes no subject has, are dropped and counted. The rest is
`tools/importers/range_bearing.py`.
"""

import gzip
import os
import zlib

import numpy as np

from tools.importers.range_bearing import ImportError_, RangeBearingData, increasing

MAX_TEXT_BYTES = 256 * 1024 * 1024  # a robot's largest file is ~5 MB; more is not this dataset (or a gzip bomb)
ROBOTS = range(1, 6)  # subjects 1-5


def dataset_file(folder, name):
    """The path of `name` (.dat) in `folder`, or of its gzipped copy; ImportError_ when neither is there."""
    for candidate in (name, name + ".gz"):
        path = os.path.join(folder, candidate)
        if os.path.isfile(path):
            return path
    raise ImportError_(f"{folder}: no {name} (nor {name}.gz): not an MRCLAM dataset folder, or no such robot")


def read_rows(path, columns):
    """The numeric rows of a dataset text file as an (n, columns) array (extra columns
    ignored); ImportError_ naming the file and line for anything else."""
    try:
        opener = gzip.open if path.endswith(".gz") else open
        with opener(path, "rb") as f:
            raw = f.read(MAX_TEXT_BYTES + 1)
    except (OSError, EOFError, zlib.error) as e:
        raise ImportError_(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    if len(raw) > MAX_TEXT_BYTES:
        raise ImportError_(f"{path}: more than {MAX_TEXT_BYTES >> 20} MB of text: not an MRCLAM file")
    rows = []
    for n, line in enumerate(raw.decode("ascii", errors="replace").splitlines(), 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        try:
            values = [float(v) for v in tok[:columns]]
        except ValueError:
            raise ImportError_(f"{path}: line {n}: expected {columns} numbers, got {line.strip()[:60]!r}") from None
        if len(values) < columns or not np.isfinite(values).all():
            raise ImportError_(f"{path}: line {n}: expected {columns} finite numbers, got {line.strip()[:60]!r}")
        rows.append(values)
    return np.array(rows, dtype=float).reshape(-1, columns)


def read_mrclam(folder, robot):
    """Robot `robot` (1-5) of the MRCLAM dataset in `folder` as RangeBearingData."""
    if robot not in ROBOTS:
        raise ImportError_(f"--robot must be one of 1-5 (the dataset's robots), got {robot}")
    if not os.path.isdir(folder):
        raise ImportError_(f"{folder}: no such folder (give the dataset's folder, e.g. MRCLAM_Dataset6)")
    barcodes = read_rows(dataset_file(folder, "Barcodes.dat"), 2)
    subject_of = {int(b): int(s) for s, b in barcodes}
    marks = read_rows(dataset_file(folder, "Landmark_Groundtruth.dat"), 3)
    landmarks = [(int(s), float(x), float(y)) for s, x, y in marks]
    known = {lid for lid, _, _ in landmarks}
    velocities = read_rows(dataset_file(folder, f"Robot{robot}_Odometry.dat"), 3)
    truth = read_rows(dataset_file(folder, f"Robot{robot}_Groundtruth.dat"), 4)
    seen = read_rows(dataset_file(folder, f"Robot{robot}_Measurement.dat"), 4)
    subject = np.array([subject_of.get(int(b), -1) if b == int(b) else -1 for b in seen[:, 1]], dtype=int)
    robots = np.isin(subject, list(ROBOTS))
    landmark = np.isin(subject, list(known))
    counts = {"other_robot_sightings": int(robots.sum()), "unknown_barcodes": int((~robots & ~landmark).sum()),
              "bad_ranges": int((landmark & ~(seen[:, 2] > 0)).sum())}
    keep = landmark & (seen[:, 2] > 0)
    rows = seen[keep]
    sightings = (rows[:, 0], subject[keep].tolist(), rows[:, 2], rows[:, 3])
    truth = truth[increasing(truth[:, 0])]  # interpolation needs increasing times
    return RangeBearingData(name=f"{os.path.basename(os.path.normpath(folder))} robot {robot}", landmarks=landmarks,
                            velocities=velocities, sightings=sightings, truth=truth, counts=counts)
