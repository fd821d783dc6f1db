"""Calibration from logs: samples CSV, fit, file, and its use by replay."""

import numpy as np
import pytest

from calib.fit import CalibrationError, fit_polynomial
from calib.samples import SamplesError, read_samples
from onboard.landmarks.distance_correction import load_calibration
from tools.cli import main


def test_fit_recovers_a_known_polynomial_despite_outliers():
    """The robot's measured distance is the noisy one (the tape is exact): samples of a
    known correction, their noise in what was measured, 20 landmarks misread."""
    rng = np.random.default_rng(0)
    a = (0.05, 1.02, 0.03, 0.004)
    grid = np.linspace(0.2, 5.0, 2000)
    correct = a[0] + a[1] * grid + a[2] * grid**2 + a[3] * grid**3  # actual from measured: increasing
    y = rng.uniform(0.4, 4.8, 800)  # actual
    x = np.interp(y, correct, grid) * (1 + rng.normal(0, 0.005, y.size))  # measured: the inverse, noisy
    y[:20] += 2.0  # misread landmarks
    cal, kept = fit_polynomial(x, y)
    assert kept[:20].sum() == 0 and kept[20:].mean() > 0.98
    np.testing.assert_allclose(cal.coefficients, a, atol=0.02)
    assert cal.valid_range[0] >= 0.3 and cal.valid_range[1] <= 4.5


def test_fit_refuses_too_few_samples():
    with pytest.raises(CalibrationError, match="too few samples"):
        fit_polynomial([1.0, 2.0, 3.0], [1.1, 2.2, 3.4])


def test_from_log_fit_replay(tmp_path, capsys):
    log, samples, cal = tmp_path / "c.log", tmp_path / "s.csv", tmp_path / "cal.toml"
    assert main(["sim", "--scenario", "random-walk", "--seconds", "60", "--seed", "77", "--record", str(log)]) == 0
    assert main(["calib", "from-log", str(log), str(log), "--out", str(samples)]) == 0
    rows = read_samples(samples)
    assert len(rows) > 500 and rows[0].count == 1
    assert main(["calib", "fit", str(samples), "--out", str(cal), "--robot", "test"]) == 0
    out = capsys.readouterr().out
    assert "before RMS" in out and "after  RMS" in out
    correction = load_calibration(cal)
    assert not correction.is_identity
    # the fitted correction undoes the far-range underestimate for a landmark at a given
    # true distance (what the sensor model compares a particle's prediction with): the
    # correction inverts the mean measurement curve, so samples are selected by their
    # true distance, as `calib check` bands them
    far = [r for r in rows if 3.0 < r.actual <= correction.correct([correction.valid_range[1]])[0][0]]
    raw = np.mean([(r.measured - r.actual) / r.actual for r in far])
    fixed = np.mean([(correction.correct([r.measured])[0][0] - r.actual) / r.actual for r in far])
    assert raw < -0.07 and abs(fixed) < 0.03  # the simulator underestimates 9-20 % beyond 3 m
    assert main(["replay", str(log), "--calibration", str(cal), "--out", str(tmp_path / "e.jsonl")]) == 0


def test_bad_samples_file_is_one_line(tmp_path, capsys):
    p = tmp_path / "s.csv"
    p.write_text("landmark,measured,actual,bearing,count,spread,time\ngoal-blue,1.0,oops,0,1,0,0\n")
    with pytest.raises(SamplesError, match="row 2: column 'actual'"):
        read_samples(p)
    assert main(["calib", "fit", str(p), "--out", str(tmp_path / "c.toml")]) == 2
    p.write_text("a,b\n")
    assert main(["calib", "fit", str(p), "--out", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "row 2" in err[0] and "header" in err[1]
