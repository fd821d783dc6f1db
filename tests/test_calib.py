"""Calibration from logs: samples CSV, fit, file, and its use by replay."""

import numpy as np
import pytest

from calib.fit import CalibrationError, fit_polynomial
from calib.samples import SamplesError, read_samples
from onboard.landmarks.distance_correction import load_calibration
from tools.cli import main


def test_fit_recovers_a_known_polynomial_despite_outliers():
    rng = np.random.default_rng(0)
    x = rng.uniform(0.3, 4.5, 800)
    a = (0.05, 1.02, 0.03, 0.004)
    y = a[0] + a[1] * x + a[2] * x**2 + a[3] * x**3 + rng.normal(0, 0.01, len(x))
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
    # the fitted correction undoes the far-range underestimate. Samples are selected
    # by what the robot measured (the fit's input), since selecting by the true
    # distance biases the comparison by the measurement noise itself.
    far = [r for r in rows if 3.0 < r.measured <= correction.valid_range[1]]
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
