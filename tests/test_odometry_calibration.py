"""Odometry calibration: the fit recovers a known bias from simulated logs with truth,
localization with it beats without, the on-robot procedure measures it, and the
runtime applies it (walk-engine and leg odometry) and records it for replays."""

import io
import json
import math

import pytest

from calib.odometry import fit_logs, series_of
from calib.odometry_collect import collect_odometry
from hal.registry import open_backend
from onboard.angles import wrap_angle
from onboard.errors import ConfigError
from onboard.logs.log_format import LogReader, read_log
from onboard.runtime.odometry_calibration import OdometryCalibration, load_odometry_calibration
from tools.cli import main

BIASES = {  # the simulator's slip and drift -> the factors a fit should find
    "short": ({"slip_translation": 0.08, "slip_rotation": 0.10, "drift": 0.05}, (0.92, 0.90, 0.05)),
    "long": ({"slip_translation": -0.10, "slip_rotation": 0.10, "drift": -0.03}, (1.10, 0.90, -0.03)),
}


def _sim_config(tmp_path, name):
    path = tmp_path / f"{name}.toml"
    path.write_text("[sim]\n" + "".join(f"{k} = {v}\n" for k, v in BIASES[name][0].items()))
    return path


def _log(tmp_path, name, scenario="random-walk", seed=11):
    log = tmp_path / f"{name}-{scenario}-{seed}.log"
    assert main(["sim", "--scenario", scenario, "--seconds", "300", "--seed", str(seed), "--sim-config",
                 str(_sim_config(tmp_path, name)), "--disturbance", "mixed", "--every", "30", "--record", str(log)]) == 0
    return log


@pytest.mark.parametrize("name", sorted(BIASES))
def test_the_fit_recovers_a_known_odometry_bias(tmp_path, name):
    fit, lag = fit_logs([series_of(LogReader(str(_log(tmp_path, name))))])
    forward, turn, coupling = BIASES[name][1]
    c = fit.calibration
    print(f"{name}: true {forward} / {turn} / {coupling:+}; fitted {c.forward_scale:.4f} / {c.turn_scale:.4f} / "
          f"{c.turn_per_metre:+.4f}, lag {lag:.2f} s")  # docs/calibration.md
    assert c.forward_scale == pytest.approx(forward, rel=0.01) and c.turn_scale == pytest.approx(turn, rel=0.01)
    assert abs(c.turn_per_metre - coupling) < 0.01
    assert c.sideways_scale == 1.0 and any("sideways" in n for n in fit.notes)  # the random walk hardly strafes
    assert 0.1 <= lag <= 0.3  # the simulator's walk: a 0.25 s step, a 0.1 s body lag
    assert fit.windows >= 100 and fit.skipped > 0  # windows near the disturbances left out


def test_localization_with_the_odometry_calibration_beats_without(tmp_path, capsys):
    calibration_log = _log(tmp_path, "short")
    odom = tmp_path / "odom.toml"
    assert main(["calib", "odometry", str(calibration_log), "--out", str(odom)]) == 0
    run = _log(tmp_path, "short", scenario="figure-8", seed=21)  # another run: a 5-minute disturbed figure-8
    capsys.readouterr()
    errors = {}
    for name, extra in (("without", []), ("with", ["--odometry-calibration", str(odom)])):
        assert main(["replay", str(run), *extra]) == 0
        line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("position error"))
        errors[name] = float(line.split("mean ")[1].split(" cm")[0])
    print(f"mean position error without {errors['without']} cm, with {errors['with']} cm")  # docs/calibration.md
    assert errors["with"] < 0.85 * errors["without"], errors


def test_collect_measures_it_on_the_robot_without_truth(tmp_path):
    """The procedure on the simulator, a 'user' answering with the tape's readings (the truth)."""
    from onboard.landmarks.field import load_field

    backend = open_backend(f"sim://?seed=3&config={_sim_config(tmp_path, 'short')}", field=load_field())
    start = {}

    def ask(prompt):
        x, y, th = backend.sim.pose
        if "press Enter" in prompt:
            start["pose"] = (x, y, th)
            return ""
        x0, y0, th0 = start["pose"]
        c, s = math.cos(th0), math.sin(th0)
        if "along the tape" in prompt:
            return f"{c * (x - x0) + s * (y - y0):.3f}"  # a tape reads millimetres
        if "side of the tape" in prompt:
            return f"{-s * (x - x0) + c * (y - y0):.3f}"
        return f"{math.degrees(wrap_angle(th - th0)):.0f}"  # a protractor reads degrees

    cal, stats = collect_odometry(backend, 1.0, 2, ask=ask, say=lambda line: None)
    print(f"collect: forward {cal.forward_scale:.3f}, turn {cal.turn_scale:.3f}, "
          f"turn_per_metre {cal.turn_per_metre:+.3f}")  # docs/calibration.md
    assert cal.forward_scale == pytest.approx(0.92, rel=0.02) and cal.turn_scale == pytest.approx(0.90, rel=0.02)
    assert abs(cal.turn_per_metre - 0.05) < 0.02 and cal.sideways_scale == 1.0
    assert stats["distance_reported"] == pytest.approx(1.0, abs=0.01)


def test_the_cli_collect_and_merge_into_a_calibration_file(tmp_path, monkeypatch, capsys):
    cal = tmp_path / "cal.toml"
    cal.write_text("[calibration]\ncoefficients = [0.0, 1.1]\nvalid_range = [0.5, 5.0]\n")
    monkeypatch.setattr("sys.stdin", io.StringIO("\n0.95\n0.01\n\n-30\n"))
    assert main(["calib", "odometry", "collect", "--robot", "sim://?seed=1", "--out", str(cal)]) == 0
    assert "added [odometry] to" in capsys.readouterr().out
    odo = load_odometry_calibration(cal)
    assert odo.turn_scale == pytest.approx((720 - 30) / 720, rel=0.01) and odo.forward_scale == pytest.approx(0.95, rel=0.02)
    from onboard.landmarks.distance_correction import load_calibration

    assert load_calibration(cal).coefficients == (0.0, 1.1)  # the distance calibration kept


def test_the_runtime_applies_and_records_it(tmp_path, capsys):
    odom = tmp_path / "odom.toml"
    odom.write_text("[odometry]\nforward_scale = 0.9\nsideways_scale = 0.9\nturn_scale = 0.95\nturn_per_metre = 0.02\n")
    for odometry in ("walk-engine", "legs"):
        robot = tmp_path / f"{odometry}.toml"
        robot.write_text(f'[runtime]\nodometry_calibration = "odom.toml"\nodometry = "{odometry}"\n')
        log = tmp_path / f"{odometry}.log"
        assert main(["run", "--config", str(robot), "--hal", "sim://?seed=2&scenario=figure-8", "--cycles", "200",
                     "--fast", "--telemetry", "none", "--quiet", "--record", str(log)]) == 0
        header = next(read_log(log))
        assert header["odometry_calibration"] == OdometryCalibration(0.9, 0.9, 0.95, 0.02).to_dict()
        assert main(["replay", str(log), "--verify"]) == 0  # the replay applies it as the robot did
        plain = tmp_path / f"{odometry}-plain.jsonl"
        assert main(["replay", str(log), "--odometry-calibration", str(tmp_path / "none.toml")]) == 2  # missing: an error
        identity = tmp_path / "identity.toml"
        identity.write_text("[odometry]\n")
        assert main(["replay", str(log), "--odometry-calibration", str(identity), "--out", str(plain)]) == 0
        recorded = [(r["x"], r["y"]) for r in read_log(log) if r["type"] == "estimate"]
        without = [(d["x"], d["y"]) for d in map(json.loads, plain.read_text().splitlines())]
        assert len(without) == len(recorded) and without != recorded  # the calibration made a difference


@pytest.mark.parametrize("table, message", [
    ("forward_scale = 3.0", "forward_scale must be in 0.5..2"),
    ("turn_per_metre = 1.0", "turn_per_metre must be within"),
    ("forward = 1.0", "unknown key 'forward'"),
    ("turn_scale = nan", "must be finite"),
])
def test_a_bad_odometry_table_is_refused_naming_the_file(tmp_path, table, message):
    path = tmp_path / "odom.toml"
    path.write_text(f"[odometry]\n{table}\n")
    with pytest.raises(ConfigError, match=message) as e:
        load_odometry_calibration(path)
    assert str(e.value).startswith(str(path))


def test_a_new_distance_fit_keeps_the_files_odometry(tmp_path, capsys):
    cal = tmp_path / "cal.toml"
    log = _log(tmp_path, "short")
    assert main(["calib", "odometry", str(log), "--out", str(cal)]) == 0
    odometry = load_odometry_calibration(cal)
    assert main(["calib", "from-log", str(log), "--out", str(tmp_path / "s.csv")]) == 0
    assert main(["calib", "fit", str(tmp_path / "s.csv"), "--out", str(cal)]) == 0
    assert "(its odometry tables kept)" in capsys.readouterr().out
    assert load_odometry_calibration(cal) == odometry
    import tomllib

    data = tomllib.loads(cal.read_text())
    assert "odometry" in data["statistics"] and "shared" in data["statistics"] and "robot" in data["provenance"]
