"""Real range-bearing landmark data (issue 31): `import mrclam`, the header's `distances`,
`calib noise`, `bench --landmark-logs`. On a synthetic dataset of MRCLAM's shape with known
noise (tests/mrclam_synthetic.py), and on the shared real Dataset 6 where it is there."""

import gzip
import math
import os
import shutil

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import mrclam_synthetic as syn
from onboard.errors import LogError
from onboard.logs.log_format import LogReader, LogWriter, read_log
from onboard.runtime.config import load_robot_config
from onboard.runtime.settings import build_driver, settings_from_header, settings_header, with_overrides
from tools.cli import main
from tools.common import shared_data
from tools.importers.range_bearing import arc, empty_frame_times, group_frames

DATASET6 = shared_data("mrclam")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mrclam") / "Synthetic"
    robots = syn.write_dataset(folder, duration=180.0)
    return folder, robots


@pytest.fixture(scope="module")
def imported(dataset, tmp_path_factory):
    folder, _ = dataset
    out = tmp_path_factory.mktemp("logs")
    logs = [out / f"robot{r}.log" for r in (1, 2)]
    for r, log in zip((1, 2), logs):
        assert main(["import", "mrclam", str(folder), "--robot", str(r), "--out", str(log)]) == 0
    return logs


def test_arcs_compose_to_the_exact_motion():
    """An arc of (v, w) over dt is the constant-curvature motion: split in pieces it composes to
    the same, and a straight line when w is 0."""
    from onboard.filter.motion_model import compose_one

    v, w, dt = 0.3, 0.7, 2.0
    whole = compose_one(0.0, 0.0, 0.0, *arc(v, w, dt))
    x = y = th = 0.0
    for _ in range(8):
        x, y, th = compose_one(x, y, th, *arc(v, w, dt / 8))
    assert np.allclose((x, y, th), whole, atol=1e-12)
    r = v / w  # on the circle of radius v / w
    assert np.allclose(whole, (r * math.sin(w * dt), r * (1 - math.cos(w * dt)), w * dt), atol=1e-12)
    assert np.allclose(arc(0.5, 0.0, 2.0), (1.0, 0.0, 0.0))


def test_frames_and_the_empty_ones_between_them():
    t = np.array([0.0, 0.001, 0.25, 0.251, 0.5, 2.0])
    assert group_frames(t).tolist() == [0, 2, 4, 5]
    empty = empty_frame_times(np.array([0.0, 0.25, 0.5, 2.0]), 0.0, 2.6, 0.25)
    assert np.allclose(empty, [0.75, 1.0, 1.25, 1.5, 1.75, 2.25])  # none within half a period of a frame


def test_import_writes_the_dataset_as_a_log(dataset, imported):
    folder, robots = dataset
    records = list(read_log(imported[0]))
    header = records[0]
    assert header["source"] == "mrclam" and header["distances"] == "metric"
    offset = np.array(header["field_offset"])
    xy = np.array(list(syn.LANDMARKS.values()))
    assert np.allclose(offset, (xy.min(0) + xy.max(0)) / 2)  # the field's origin: the landmarks' middle
    field = header["field"]
    assert [lm["id"] for lm in field["landmarks"]] == list(syn.LANDMARKS)  # subject numbers
    assert all(np.allclose((lm["x"], lm["y"]), np.array(syn.LANDMARKS[lm["id"]]) - offset) for lm in field["landmarks"])
    counts = header["import"]
    assert counts["other_robot_sightings"] > 0 and counts["unknown_barcodes"] > 0  # dropped and counted
    frames = [r for r in records if r["type"] == "landmarks"]
    ids = {o["landmark"] for f in frames for o in f["observations"]}
    assert ids <= set(syn.LANDMARKS)  # no robot, no unknown barcode
    assert counts["empty_frames"] == sum(not f["observations"] for f in frames) > 0
    assert counts["frames_with_sightings"] == sum(bool(f["observations"]) for f in frames)
    gaps = np.diff([f["t"] for f in frames])
    assert gaps.max() < 1.5 / syn.CAMERA_RATE  # a frame every period, seen something or not
    # truth just before every frame, at its time: the motion capture interpolated
    for i, r in enumerate(records[1:], 1):
        if r["type"] == "landmarks":
            assert records[i - 1]["type"] == "truth" and records[i - 1]["t"] == r["t"]
    cmd, truth = robots[1]
    t0 = header["time_offset"] - 1248444187.0
    sample = next(r for r in records if r["type"] == "truth" and r["t"] > 50.0)
    want = [np.interp(sample["t"] + t0, truth[:, 0], truth[:, k]) for k in (1, 2)]
    assert np.allclose((sample["x"], sample["y"]), np.array(want) - offset, atol=1e-4)
    # odometry: the commands along their arcs, cut at the frames, summing to the commanded motion
    odo = [r for r in records if r["type"] == "odometry"]
    assert len(odo) >= len(cmd) - 5
    assert math.isclose(sum(r["dtheta"] for r in odo), float(np.sum(cmd[:-1, 2] * np.diff(cmd[:, 0]))), abs_tol=0.05)


def test_gzipped_and_plain_files_read_alike(dataset, tmp_path):
    folder, _ = dataset
    plain = tmp_path / "plain"
    shutil.copytree(folder, plain)
    for name in os.listdir(plain):
        if name.endswith(".gz"):
            with gzip.open(plain / name, "rb") as f, open(plain / name[:-3], "wb") as g:
                g.write(f.read())
            os.unlink(plain / name)
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    assert main(["import", "mrclam", str(folder), "--robot", "2", "--out", str(a)]) == 0
    assert main(["import", "mrclam", str(plain), "--robot", "2", "--out", str(b)]) == 0
    ra, rb = list(read_log(a)), list(read_log(b))
    assert ra[1:] == rb[1:] and ra[0]["import"] == rb[0]["import"]


def test_import_errors_name_the_file_and_keep_what_was_there(dataset, tmp_path, capsys):
    folder, _ = dataset
    out = tmp_path / "kept.log"
    out.write_bytes(b"what the user had")
    assert main(["import", "mrclam", str(folder), "--robot", "4", "--out", str(out), "--force"]) == 2
    assert "Robot4_Odometry.dat" in capsys.readouterr().err
    assert main(["import", "mrclam", str(tmp_path / "nowhere"), "--robot", "1", "--out", str(out), "--force"]) == 2
    assert "no such folder" in capsys.readouterr().err
    broken = tmp_path / "broken"
    shutil.copytree(folder, broken)
    with open(broken / "Robot1_Measurement.dat", "a") as f:
        f.write("1248444300.0 \t 63 \t three \t 0.1\n")
    assert main(["import", "mrclam", str(broken), "--robot", "1", "--out", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert "Robot1_Measurement.dat: line" in err and "Traceback" not in err and err.count("\n") == 1
    assert main(["import", "mrclam", str(folder), "--robot", "1", "--out", str(out)]) == 2  # exists, no --force
    assert out.read_bytes() == b"what the user had"


def test_metric_distances_need_no_calibration(imported, capsys):
    """`distances: "metric"` in a header: used as measured, distance updates on, condition all
    without a calibration (a raw log without one runs hst, and says so)."""
    header = LogReader(imported[0]).header
    s = settings_from_header(header)
    assert s.distances == "metric" and s.filter_config().sensor.distances == "metric"
    assert main(["replay", str(imported[0])]) == 0
    out = capsys.readouterr().out
    assert "condition all" in out and "no distance calibration" not in out
    raw = dict(header, distances="raw")
    s = settings_from_header(raw)
    from onboard.runtime.settings import without_uncorrected_distances

    assert without_uncorrected_distances(s).filter_config().distance_updates is False
    with pytest.raises(LogError, match="distances must be one of raw, metric"):
        settings_from_header(dict(header, distances="furlongs"))
    # a --config that says nothing of distances replays the log's as the log says they are
    assert with_overrides(s, robot=load_robot_config(None)).filter_config().sensor.distances == "raw"
    metric = settings_from_header(header)
    assert with_overrides(metric, robot=load_robot_config(None)).filter_config().sensor.distances == "metric"
    assert settings_header(metric)["distances"] == "metric"  # a recording says it again


def test_a_robot_config_can_say_its_distances_are_metric(tmp_path):
    cfg = tmp_path / "ranger.toml"
    cfg.write_text('[filter.sensor]\ndistances = "metric"\n')
    robot = load_robot_config(cfg)
    assert robot.filter.sensor.distances == "metric"
    cfg.write_text('[filter.sensor]\ndistances = "yards"\n')
    from onboard.errors import ConfigError

    with pytest.raises(ConfigError, match="distances must be one of raw, metric"):
        load_robot_config(cfg)


def test_calib_noise_recovers_the_noise_the_dataset_was_made_with(dataset, imported, tmp_path, capsys):
    out = tmp_path / "noise.toml"
    assert main(["calib", "noise", *map(str, imported), "--out", str(out), "--name", "synthetic"]) == 0
    printed = capsys.readouterr().out
    assert "odometry lag" in printed and "windows inside their 95 % ellipsoid" in printed
    robot = load_robot_config(out)  # the fragment --config takes, [statistics] and [provenance] with it
    f = robot.filter
    from onboard.landmarks.sensor_model import bearing_sigma

    assert bearing_sigma(f.sensor) == pytest.approx(syn.BEARING_SIGMA, rel=0.15)
    assert f.sensor.distance_sigma == pytest.approx(syn.RANGE_SIGMA, rel=0.15)
    assert f.sensor.outlier_rate < 0.02 and f.sensor.distances == "metric"
    assert f.odometry_lag == pytest.approx(syn.LAG, abs=0.05)
    # the spread it predicts for this driving (the densities of turning and of time are one where the robot
    # turns at a steady rate): translation variance per metre, heading variance per second, as made
    cmd = dataset[1][1][0]
    dt = np.diff(cmd[:, 0])
    metres, radians, seconds = float(np.sum(cmd[:-1, 1] * dt)), float(np.sum(np.abs(cmd[:-1, 2]) * dt)), float(dt.sum())
    m = f.motion
    per_metre = m.trans_per_metre ** 2 + (m.trans_per_radian ** 2 * radians + m.trans_per_second ** 2 * seconds) / metres
    per_second = (m.rot_per_radian ** 2 * radians + m.rot_per_metre ** 2 * metres) / seconds + m.rot_per_second ** 2
    true_per_second = syn.MOTION["rot_per_radian"] ** 2 * radians / seconds + syn.MOTION["rot_per_second"] ** 2
    assert 0.6 <= per_metre / syn.MOTION["trans_per_metre"] ** 2 <= 1.6, per_metre
    assert 0.6 <= per_second / true_per_second <= 1.6, (per_second, true_per_second)
    # what follows from a calibrated model
    assert f.weighting == "importance" and f.reseed.fit_threshold == 0.0 and f.reseed.min_fraction == 0.0
    assert f.reseed.bearing_sigma == pytest.approx(bearing_sigma(f.sensor))
    import tomllib

    data = tomllib.loads(out.read_text())
    assert data["provenance"]["noise"]["robot"] == "synthetic" and data["statistics"]["noise"]["sightings"] > 500
    assert all(v >= 0.85 for v in data["statistics"]["noise"]["motion_covered"].values())


def test_calib_noise_refuses_what_it_cannot_fit(imported, tmp_path, capsys):
    out = tmp_path / "noise.toml"
    out.write_text("# kept\n")
    header, records = LogReader(imported[0]).header, list(read_log(imported[0]))[1:]
    short = tmp_path / "short.log"
    with LogWriter(short) as w:
        w.write(header)
        for r in records[:200]:
            w.write(r)
    assert main(["calib", "noise", str(short), "--out", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert "sightings with truth" in err or "windows" in err
    no_truth = tmp_path / "no_truth.log"
    with LogWriter(no_truth) as w:
        w.write(header)
        for r in records:
            if r["type"] != "truth":
                w.write(r)
    assert main(["calib", "noise", str(no_truth), "--out", str(out), "--force"]) == 2
    assert out.read_text() == "# kept\n"


def test_calibrated_noise_localizes_better_than_the_defaults(imported, tmp_path):
    """On the synthetic robots, from a uniform start: the fitted noise beats the defaults after
    the first fix (the dataset's noise is sharper than eq. 4's), and neither jumps after it."""
    from tools.experiments.landmark_logs import localize

    out = tmp_path / "noise.toml"
    assert main(["calib", "noise", *map(str, imported), "--out", str(out)]) == 0
    calibrated = load_robot_config(out)
    for log in imported:
        d = [localize(log, None, seed).track for seed in (0, 1)]
        c = [localize(log, calibrated, seed).track for seed in (0, 1)]
        assert np.mean([t.median for t in c]) < np.mean([t.median for t in d]), log
        assert all(t.jumps == 0 for t in c) and all(t.first_fix_s < 20 for t in c)


def test_the_ekf_tracks_noise_free_data_exactly(dataset, imported):
    """The reference EKF with the true noise on the synthetic log: it stays within a few cm."""
    from tools.experiments.landmark_logs import reference_ekf
    from onboard.landmarks.sensor_model import sharpness_of
    import dataclasses

    robot = load_robot_config(None)
    f = robot.filter
    f = dataclasses.replace(f, sensor=dataclasses.replace(f.sensor, bearing_sharpness=sharpness_of(syn.BEARING_SIGMA),
                                                          distance_sigma=syn.RANGE_SIGMA))
    run = reference_ekf(imported[0], dataclasses.replace(robot, filter=f))
    assert run.track.first_fix_s == 0.0 and run.track.median < 0.05


def test_bench_landmark_logs_runs_end_to_end(dataset, tmp_path, capsys):
    folder, _ = dataset
    md = tmp_path / "results.md"
    assert main(["bench", "--landmark-logs", str(folder), "--seeds", "1", "--markdown", str(md)]) == 0
    out = capsys.readouterr().out
    for row in ("defaults", "calib noise", "EKF (true start)"):
        assert out.count(row) == 2  # both robots
    table = md.read_text()
    assert table.startswith("| dataset, robot | filter |") and table.count("\n") == 2 + 3 * 2


def test_bench_landmark_logs_refuses_a_folder_that_is_not_a_dataset(tmp_path, capsys):
    assert main(["bench", "--landmark-logs", str(tmp_path)]) == 2
    assert "not an MRCLAM dataset folder" in capsys.readouterr().err


needs_dataset6 = pytest.mark.skipif(DATASET6 is None or not (DATASET6 / "MRCLAM_Dataset6").is_dir(),
                                    reason="the shared MRCLAM Dataset 6 is not here (../shared/data/mrclam)")


@needs_dataset6
def test_dataset6_imports_as_the_dataset_says(tmp_path):
    out = tmp_path / "r1.log"
    assert main(["import", "mrclam", str(DATASET6 / "MRCLAM_Dataset6"), "--robot", "1", "--out", str(out)]) == 0
    header = LogReader(out).header
    c = header["import"]
    # from the dataset's files: robot 1 saw the other robots 407 times and barcode 43 (no subject) once
    assert c["other_robot_sightings"] == 407 and c["unknown_barcodes"] == 1 and c["observations"] == 1534
    assert len(header["field"]["landmarks"]) == 15 and header["distances"] == "metric"


@needs_dataset6
@pytest.mark.slow
def test_dataset6_calibrated_beats_the_defaults_on_every_robot(tmp_path):
    """The issue's checks on the shared real data, 2 seeds: the noise calib noise fits on the
    dataset beats the defaults on every robot (mean error), and no jump over 1 m after the first
    fix (docs/results/landmark-logs.md has the 10-seed figures)."""
    from tools.experiments.landmark_logs import localize, prepare

    logs, noise = prepare(str(DATASET6 / "MRCLAM_Dataset6"), str(tmp_path))
    calibrated = load_robot_config(noise)
    for log in logs:
        d = [localize(log, None, seed).track for seed in (0, 1)]
        c = [localize(log, calibrated, seed).track for seed in (0, 1)]
        assert np.mean([t.mean for t in c]) < np.mean([t.mean for t in d]), log
        assert np.mean([t.mean_after for t in c]) < 0.25 and sum(t.jumps for t in c) <= 1, log


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=400), st.integers(1, 5))
def test_a_dataset_file_of_garbage_is_a_one_line_error(tmp_path_factory, raw, columns):
    """read_rows on anything: numeric rows or ImportError_ naming the file, never another exception."""
    from tools.importers.mrclam import read_rows
    from tools.importers.range_bearing import ImportError_

    folder = tmp_path_factory.mktemp("garbage")
    path = folder / "Robot1_Measurement.dat"
    path.write_bytes(raw)
    packed = gzip.compress(b"1 2 3 4\n" * 50)
    cut = folder / "Robot1_Odometry.dat.gz"  # a gzip whose stream is damaged
    cut.write_bytes(packed[:12] + bytes(b ^ 0x55 for b in packed[12:30]) + packed[30:])
    with pytest.raises(ImportError_, match="Robot1_Odometry.dat.gz: cannot read"):
        read_rows(str(cut), 3)
    try:
        rows = read_rows(str(path), columns)
    except ImportError_ as e:
        assert str(path) in str(e) and "\n" not in str(e)
    else:
        assert rows.shape[1] == columns and np.isfinite(rows).all()
