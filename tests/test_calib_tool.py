"""The calibration tool: refusals, robust and automatic fits, the file, check,
collect on the simulator, and the paper's 5 % figure on averaged samples."""

import io
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from calib.collect import measure
from calib.fit import CalibrationError, check_monotonic, check_range, choose_degree, fit_group, fit_polynomial
from calib.samples import Sample, read_samples, write_samples
from hal.sim.sim_backend import SimBackend
from hal.sim.simulator import SimConfig, distance_bias
from onboard.landmarks.distance_correction import load_calibration
from onboard.vision.detector import CameraReader
from tools.cli import main


def _write(path, measured, actual):
    write_samples(path, [Sample("goal-yellow", float(m), float(a), 0.0) for m, a in zip(measured, actual)])
    return path


def _biased(d):
    return d * (1 - distance_bias(d, SimConfig()))


def test_refusals(tmp_path, capsys):
    x = np.linspace(1.0, 4.0, 40)
    assert main(["calib", "fit", str(_write(tmp_path / "few.csv", x[:6], x[:6])), "--out", str(tmp_path / "c.toml")]) == 2
    narrow = np.linspace(2.0, 2.6, 40)
    assert main(["calib", "fit", str(_write(tmp_path / "narrow.csv", narrow, narrow)), "--out", str(tmp_path / "c.toml")]) == 2
    wavy = 3.0 - (x - 2.5) ** 2  # actual falls as measured grows past 2.5 m: no correction can be trusted
    assert main(["calib", "fit", str(_write(tmp_path / "wavy.csv", x, wavy)), "--out", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3
    assert "too few samples" in err[0] and "too narrow" in err[1]
    assert "decreases between" in err[2] or "is not positive" in err[2]
    assert not (tmp_path / "c.toml").exists()  # nothing written when refused
    with pytest.raises(CalibrationError):
        check_range(np.array([3.0, 3.4]))
    cal, _ = fit_polynomial(x, wavy, degree=2)
    with pytest.raises(CalibrationError, match="the fitted correction: the correction (decreases between|is not positive)"):
        check_monotonic(cal)


def test_robust_fit_with_10_percent_outliers():
    rng = np.random.default_rng(4)
    actual = rng.uniform(0.5, 4.5, 400)
    measured = _biased(actual) * (1 + 0.02 * rng.standard_normal(400))
    bad = rng.random(400) < 0.10
    actual_seen = np.where(bad, rng.uniform(0.3, 6.0, 400), actual)  # 10 % misread or mistyped
    cal, kept = fit_polynomial(measured, actual_seen, degree=3)
    assert (~kept[bad]).mean() > 0.7 and kept[~bad].mean() > 0.95
    x = np.linspace(*cal.valid_range, 50)
    truth = np.interp(x, _biased(np.linspace(0.3, 6, 500)), np.linspace(0.3, 6, 500))
    assert np.max(np.abs(cal.correct(x)[0] / truth - 1)) < 0.02


def test_auto_degree_prefers_the_simplest_good_curve():
    rng = np.random.default_rng(1)
    x = rng.uniform(0.5, 4.5, 300)
    assert choose_degree(x, 0.1 + 1.1 * x + 0.002 * rng.standard_normal(300))[0] == 1  # a straight line is enough
    # a measurement curve that reads short by a share growing with the distance (the noise in the measured one)
    actual = rng.uniform(0.5, 4.5, 300)
    assert choose_degree(actual * (1 - 0.04 * actual) + 0.002 * rng.standard_normal(300), actual)[0] == 2


def test_auto_degree_falls_back_to_a_curve_the_robot_would_load():
    """Cross-validation likes the cubic of a flattening far end, but the cubic turns down there
    (every loader refuses it): auto takes the next lower degree; an explicit 3 is refused."""
    rng = np.random.default_rng(0)
    x = rng.uniform(1, 4.5, 300)
    y = np.where(x < 3, x, x - 0.35 * (x - 3) ** 2) + rng.normal(0, 0.01, x.size)
    assert choose_degree(x, y)[0] == 3
    cal, _, degree, _ = fit_group(x, y, "auto")
    assert degree == 2
    check_monotonic(cal)
    with pytest.raises(CalibrationError, match="decreases between|slope at its far end"):
        fit_group(x, y, "3")


def test_file_round_trip(tmp_path, capsys):
    rng = np.random.default_rng(2)
    actual = rng.uniform(0.5, 4.5, 200)
    samples = _write(tmp_path / "s.csv", _biased(actual), actual)
    out = tmp_path / "cal.toml"
    assert main(["calib", "fit", str(samples), "--degree", "auto", "--out", str(out), "--robot", "ers7-3",
                 "--plot", str(tmp_path / "fit.png")]) == 0
    text = out.read_text()
    assert "[statistics.shared]" in text and "[statistics.goal]" in text and 'robot = "ers7-3"' in text
    assert "degree = " in text and "[calibration.goal]" in text  # the goal kind's own polynomial
    cal = load_calibration(out)
    assert cal.valid_range[0] == pytest.approx(_biased(actual).min(), abs=1e-6)
    report = capsys.readouterr().out
    assert "per band: n, median / max error" in report and (tmp_path / "fit.png").stat().st_size > 1000


def _averaged_samples(field, bias_far=0.20, positions=40, seed=0):
    """What `calib collect` gives: the robot placed at known distances from a goal, 30 frames averaged."""
    cfg = SimConfig(bias_far=bias_far)
    rng = np.random.default_rng(seed)
    backend = SimBackend(field, seed=seed, sim_cfg=cfg)
    camera = CameraReader(field)
    goal = field.landmarks[field.index["goal-yellow"]]
    out = []
    for d in np.linspace(0.5, 4.4, positions):
        a = rng.uniform(-0.6, 0.6)
        x, y = goal.x - d * math.cos(a), goal.y - d * math.sin(a)
        backend.sim.place((x, y, a))
        backend.head(0.0)  # look straight at it
        m = measure(backend, "goal-yellow", camera, frames=30)
        if m is not None:
            out.append((m.distance, math.hypot(goal.x - x, goal.y - y)))
    return np.array(out)


def test_the_papers_figure_on_averaged_samples(field):
    """Averaged samples from the simulator's default bias (about 20 % short at the far end):
    at most 5 % error after correction over the sampled range (the paper's figure)."""
    s = _averaged_samples(field)
    raw = np.abs(s[:, 0] / s[:, 1] - 1)
    assert len(s) >= 35 and raw.max() > 0.12
    cal, kept = fit_polynomial(s[:, 0], s[:, 1], degree=3)
    after = np.abs(cal.correct(s[kept, 0])[0] / s[kept, 1] - 1)
    assert after.max() <= 0.05


def test_check_holds_on_fresh_samples_and_flags_another_bias(field, tmp_path, capsys):
    def csv(name, s):
        return _write(tmp_path / name, s[:, 0], s[:, 1])

    fit_on = csv("a.csv", _averaged_samples(field, seed=1))
    assert main(["calib", "fit", str(fit_on), "--out", str(tmp_path / "cal.toml")]) == 0
    fresh = csv("b.csv", _averaged_samples(field, seed=2))
    other = csv("c.csv", _averaged_samples(field, bias_far=0.40, seed=3))
    assert main(["calib", "check", str(tmp_path / "cal.toml"), str(fresh)]) == 0
    assert main(["calib", "check", str(tmp_path / "cal.toml"), str(other)]) == 1
    out = capsys.readouterr().out
    assert "HOLDS" in out and "DOES NOT HOLD" in out


def test_collect_on_the_simulator(tmp_path, monkeypatch, capsys):
    out = tmp_path / "collected.csv"
    # a sample, an undo, a sample, a typo, a sample with the landmark behind the robot, quit
    monkeypatch.setattr("sys.stdin", io.StringIO("3.0\nu\n3.0\nthree\n3.0\nq\n"))
    assert main(["calib", "collect", "--robot", "sim://?x=-0.8&y=0&theta=0", "--landmark", "goal-yellow",
                 "--out", str(out), "--frames", "20"]) == 0
    text = capsys.readouterr().out
    assert "undone" in text and "not a distance: 'three'" in text
    rows = read_samples(out)
    assert len(rows) == 2 and all(r.count == 20 and r.actual == 3.0 for r in rows)
    assert all(0.8 < r.measured / r.actual < 0.97 for r in rows)  # the simulator's bias at 3 m
    monkeypatch.setattr("sys.stdin", io.StringIO("2.0\n"))
    assert main(["calib", "collect", "--robot", "sim://?x=-0.8&y=0&theta=3.1416", "--landmark", "goal-yellow",
                 "--out", str(out)]) == 0
    assert "not in view" in capsys.readouterr().out
    assert len(read_samples(out)) == 2  # nothing lost, nothing added


def _kinds(field, n, kind="goal"):
    return np.array([kind] * n)


def test_check_agrees_with_fit_on_the_fits_own_samples_and_another_days(tmp_path, capsys):
    """The issue's first finding: `fit` left outliers out and `check` did not, so a fit's own
    samples did not hold. Now both use one rule and one banding."""
    logs = {}
    for seed in (1000003, 1000004):
        logs[seed] = tmp_path / f"day{seed}.log"
        assert main(["sim", "--scenario", "random-walk", "--seconds", "60", "--seed", str(seed), "--record",
                     str(logs[seed])]) == 0
        assert main(["calib", "from-log", str(logs[seed]), "--out", str(tmp_path / f"day{seed}.csv")]) == 0
    cal = tmp_path / "cal.toml"
    assert main(["calib", "fit", str(tmp_path / "day1000003.csv"), "--degree", "auto", "--out", str(cal)]) == 0
    fitted = capsys.readouterr().out
    assert main(["calib", "check", str(cal), str(tmp_path / "day1000003.csv")]) == 0
    checked = capsys.readouterr().out
    band_lines = [ln for ln in checked.splitlines() if ln.startswith("    ")]
    assert band_lines and all(ln in fitted for ln in band_lines)  # the very same bands, the same numbers
    assert main(["calib", "check", str(cal), str(tmp_path / "day1000004.csv")]) == 0
    assert "HOLDS" in capsys.readouterr().out


def test_the_tolerance_is_in_percent_and_named_so(field, tmp_path, capsys):
    s = _averaged_samples(field, seed=1)
    fit_on = _write(tmp_path / "a.csv", s[:, 0], s[:, 1])
    assert main(["calib", "fit", str(fit_on), "--out", str(tmp_path / "cal.toml")]) == 0
    drifted = _write(tmp_path / "b.csv", s[:, 0] * 0.9, s[:, 1])
    assert main(["calib", "check", str(tmp_path / "cal.toml"), str(drifted), "--tolerance-percent", "5"]) == 1
    assert main(["calib", "check", str(tmp_path / "cal.toml"), str(drifted), "--tolerance-percent", "20"]) == 0
    # the old spelling is an abbreviation of the new option: 5 now means 5 %, never 500 %
    assert main(["calib", "check", str(tmp_path / "cal.toml"), str(drifted), "--tolerance", "5"]) == 1
    assert main(["calib", "check", str(tmp_path / "cal.toml"), str(drifted), "--tolerance-percent", "500"]) == 2


def test_checks_power_against_a_drifting_bias(field):
    """How often `check` (5 % per band) flags the camera reading 3, 5 and 10 % shorter than on
    the day it was calibrated, on 20 other days of averaged samples (40 positions, as the
    how-to takes them); and how often it holds on an unchanged robot. Measured rates:
    unchanged 0/20 flagged, 3 % 0/20, 5 % 19/20, 10 % 20/20 (docs/calibration.md)."""
    from calib.fit import fit_by_kind, judge

    base = _averaged_samples(field, seed=1)
    cal, _, _ = fit_by_kind(base[:, 0], base[:, 1], _kinds(field, len(base)), degree="3")
    days = [_averaged_samples(field, seed=100 + i) for i in range(20)]
    flagged = {}
    for drift in (0.0, 0.03, 0.05, 0.10):
        results = [judge(cal, d[:, 0] * (1 - drift), d[:, 1], _kinds(field, len(d)), 5.0) for d in days]
        flagged[drift] = sum(not holds for holds, _, _ in results)
        print(f"drift {100 * drift:g} %: flagged {flagged[drift]} of {len(days)}, worst band median error "
              f"{np.median([w for _, _, w in results]):.1f} % (median over days)")  # docs/calibration.md's table
    assert flagged[0.0] <= 1  # an unchanged robot holds (a false alarm at most 1 day in 20)
    assert flagged[0.03] <= 12  # 3 %, inside the 5 % tolerance: flagged at most where the fit's own residual adds
    assert flagged[0.05] >= 17 and flagged[0.10] == 20


@pytest.mark.slow  # renders 3600 frames (38 s): run with -m slow
def test_per_kind_polynomials_beat_a_shared_one_on_frames_through_vision(field):
    """Rendered frames through vision: beacons read shorter than goals, so one polynomial for
    both over-corrects the goals; one per kind keeps every band within 3 % on another run."""
    from calib.fit import fit_by_kind, range_bins
    from calib.samples import as_arrays, samples_from_records
    from hal.sim.scenarios import simulate
    from onboard.landmarks.distance_correction import DistanceCorrection

    def samples(seed):
        s = samples_from_records(simulate(field, "random-walk", 60.0, seed=seed, camera="frames"), field)
        m, a = as_arrays(s)
        return m, a, np.array([field.landmarks[field.index[x.landmark]].kind for x in s])

    m, a, k = samples(1000003)
    per_kind, fits, skipped = fit_by_kind(m, a, k, degree="3")
    assert {"beacon", "goal"} <= set(fits) and not skipped
    shared = DistanceCorrection(per_kind.coefficients, per_kind.valid_range)
    m, a, k = samples(2000003)

    def worst(cal, kind):
        poly = cal.for_kind(kind)
        mine = (k == kind) & (m >= poly.valid_range[0]) & (m <= poly.valid_range[1])
        bands = [b for b in range_bins(m[mine], a[mine], DistanceCorrection(poly.coefficients, poly.valid_range))
                 if b[2] >= 20]
        return max(abs(b[3]) for b in bands)

    for name, cal in (("per kind", per_kind), ("shared", shared)):
        print(f"{name}: worst band median error beacon {100 * worst(cal, 'beacon'):.1f} %, "
              f"goal {100 * worst(cal, 'goal'):.1f} %")  # docs/calibration.md
    assert worst(per_kind, "beacon") <= 0.03 and worst(per_kind, "goal") <= 0.03
    assert worst(shared, "goal") > 0.05 > worst(per_kind, "goal")  # measured: shared +9.2 %, per kind +2.1 %


def _how_to_block():
    """The shell block of docs/calibration.md's simulator walk-through, command by command."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "calibration.md").read_text()
    section = text.split("## Try it all on the simulator first", 1)[1]
    block = section.split("```sh\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_the_how_to_runs_as_written_and_ends_in_holds(tmp_path, monkeypatch, capsys):
    import shlex

    monkeypatch.chdir(tmp_path)
    commands = _how_to_block()
    assert len(commands) >= 6 and all(c.startswith("legged-mcl ") for c in commands)
    for command in commands:
        assert main(shlex.split(command)[1:]) == 0, command
        out = capsys.readouterr().out
        if " calib check " in f" {command} ":
            assert "HOLDS" in out and "DOES NOT HOLD" not in out
        if command.startswith("legged-mcl replay"):
            assert "position error mean" in out and "no distance calibration" not in out
    cal = load_calibration(tmp_path / "venue-cal.toml")
    from onboard.runtime.odometry_calibration import load_odometry_calibration

    assert cal.kinds and load_odometry_calibration(tmp_path / "venue-cal.toml").forward_scale == pytest.approx(0.92, rel=0.02)


def test_every_loader_refuses_a_decreasing_calibration(tmp_path, capsys):
    """The issue's finding: `replay`, `demo` and `run` took a decreasing polynomial without a
    word (180 cm error, "localized after never")."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[calibration]\ncoefficients = [0.5, 1.2, -0.15]\nvalid_range = [0.5, 5.0]\n")
    log = tmp_path / "run.log"
    assert main(["sim", "--scenario", "figure-8", "--seconds", "5", "--record", str(log)]) == 0
    capsys.readouterr()
    for argv in (["replay", str(log), "--calibration", str(bad)],
                 ["run", "--hal", "sim://", "--calibration", str(bad), "--cycles", "3", "--fast", "--telemetry", "none"],
                 ["demo", "--seconds", "2", "--calibration", str(bad)]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{bad}: [calibration]: the correction decreases between" in err[0], err


def test_without_a_calibration_the_default_is_never_worse_than_bearings_alone(tmp_path, capsys):
    """No calibration: `replay` (and `run`) turn distance updates off and say so; on the
    same log that is within 5 % of `--condition none` (measured 13.5 vs 13.1 cm on 300 s;
    on disturbed runs better than none), and far better than raw distances."""
    log = tmp_path / "f8.log"
    assert main(["sim", "--scenario", "figure-8", "--seconds", "120", "--seed", "7", "--record", str(log)]) == 0
    capsys.readouterr()
    mean = {}
    for name, extra in (("default", []), ("none", ["--condition", "none"]), ("raw", ["--condition", "all"])):
        assert main(["replay", str(log), *extra]) == 0
        out = capsys.readouterr().out
        mean[name] = float(out.split("position error mean ")[1].split(" cm")[0])
        if name == "default":
            assert "condition hst" in out and "note: no distance calibration: distance updates are off" in out
    assert mean["default"] <= 1.05 * mean["none"] and mean["raw"] > 1.5 * mean["default"], mean


def test_from_log_uses_a_truncated_logs_complete_records(tmp_path, capsys):
    log, cut = tmp_path / "day.log", tmp_path / "cut.log"
    assert main(["sim", "--scenario", "random-walk", "--seconds", "30", "--seed", "5", "--record", str(log)]) == 0
    data = log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # the robot switched off mid-write
    capsys.readouterr()
    assert main(["calib", "from-log", str(cut), "--out", str(tmp_path / "cut.csv")]) == 0
    out, err = capsys.readouterr()
    n = int(out.split(f"{cut}: ")[1].split(" samples")[0])
    assert n > 100 and len(read_samples(tmp_path / "cut.csv")) == n
    assert "reading ended early, every complete record before it used" in err and "truncated" in err


def test_every_calib_step_names_the_wrong_kind_of_file(tmp_path, capsys):
    log, csv = tmp_path / "day.log", tmp_path / "day.csv"
    assert main(["sim", "--scenario", "random-walk", "--seconds", "20", "--record", str(log)]) == 0
    assert main(["calib", "from-log", str(log), "--out", str(csv)]) == 0
    assert main(["calib", "fit", str(csv), "--out", str(tmp_path / "cal.toml")]) == 0
    capsys.readouterr()
    cases = [(["calib", "fit", str(log), "--out", str(tmp_path / "x.toml")], "not a samples CSV (binary, not text: a log?"),
             (["calib", "check", str(log), str(csv)], "not a TOML file (binary, not text: a log?)"),
             (["calib", "check", str(tmp_path / "cal.toml"), str(log)], "not a samples CSV"),
             (["calib", "from-log", str(csv), "--out", str(tmp_path / "y.csv")], "not a legged-mcl log"),
             (["calib", "odometry", str(csv), "--out", str(tmp_path / "o.toml")], "not a legged-mcl log"),
             (["calib", "fit", str(tmp_path / "cal.toml"), "--out", str(tmp_path / "x.toml")],
              "first row must be the header")]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (argv, err)
    assert not (tmp_path / "x.toml").exists() and not (tmp_path / "y.csv").exists()


def test_a_calibration_the_config_names_must_exist(tmp_path, capsys):
    robot = tmp_path / "robot.toml"
    robot.write_text('[runtime]\ncalibration = "venue-cal.toml"\n')
    assert main(["run", "--config", str(robot), "--hal", "sim://", "--cycles", "2", "--fast", "--telemetry", "none"]) == 2
    assert f"{tmp_path / 'venue-cal.toml'}: no such file" in capsys.readouterr().err


def test_check_holds_on_the_how_tos_own_sample_counts(field, tmp_path, capsys):
    """The how-to asks for 15-20 samples per kind: one or two per 0.5 m band. `check` judges
    what is there (thin bands pooled with their neighbours, said) and holds on the fit's own
    samples; a 10 % drift on the same counts is still caught."""
    s = _averaged_samples(field, positions=16, seed=3)
    samples = _write(tmp_path / "venue.csv", s[:, 0], s[:, 1])
    cal = tmp_path / "cal.toml"
    assert main(["calib", "fit", str(samples), "--degree", "auto", "--out", str(cal)]) == 0
    capsys.readouterr()
    assert main(["calib", "check", str(cal), str(samples)]) == 0
    out = capsys.readouterr().out
    assert "HOLDS" in out and "under 5: judged in" in out and "judged pooled with their neighbours" in out
    drifted = _write(tmp_path / "drifted.csv", s[:, 0] * 0.9, s[:, 1])
    assert main(["calib", "check", str(cal), str(drifted)]) == 1
    assert "DOES NOT HOLD" in capsys.readouterr().out
    few = _write(tmp_path / "few.csv", s[:4, 0], s[:4, 1])
    assert main(["calib", "check", str(cal), str(few)]) == 2  # nothing it can judge: said, not HOLDS
    assert "nothing to judge" in capsys.readouterr().err


@given(st.lists(st.integers(0, 12), min_size=1, max_size=14))
def test_every_band_is_judged_once_in_pools_of_enough_samples(counts):
    from calib.fit import MIN_BAND, pooled_bands

    bands = [(0.5 * k, 0.5 * k + 0.5, n) for k, n in enumerate(counts) if n > 0]
    groups = pooled_bands(bands)
    if sum(b[2] for b in bands) < MIN_BAND:
        assert groups == []
        return
    assert sorted(k for g in groups for k in g) == list(range(len(bands)))  # each band in one pool
    assert all(g == list(range(g[0], g[-1] + 1)) for g in groups)  # of neighbours
    assert all(sum(bands[k][2] for k in g) >= MIN_BAND for g in groups)
    # a band with enough samples on its own is never pooled with another such band: only thin ones join it
    assert all(sum(bands[k][2] >= MIN_BAND for k in g) <= 1 for g in groups)


def test_samples_carry_their_landmarks_kind_so_a_log_with_its_own_field_fits(tmp_path, capsys):
    """A log whose field is inline (landmarks no field file names): from-log, fit and check
    need nothing but the log."""
    import onboard

    paper = (Path(onboard.__file__).parent / "data" / "fields" / "paper.toml").read_text()
    lab = tmp_path / "lab.toml"
    lab.write_text(paper.replace('name = "paper"', 'name = "lab"').replace('"beacon-pink-yellow"', '"bcn_ne"'))
    log = tmp_path / "lab.log"
    assert main(["sim", "--scenario", "random-walk", "--seconds", "40", "--seed", "5", "--field", str(lab),
                 "--record", str(log)]) == 0
    lab.unlink()  # the user has only the log
    samples, cal = tmp_path / "lab.csv", tmp_path / "lab-cal.toml"
    assert main(["calib", "from-log", str(log), "--out", str(samples)]) == 0
    rows = read_samples(samples)
    assert {r.kind for r in rows} == {"beacon", "goal"} and any(r.landmark == "bcn_ne" for r in rows)
    assert main(["calib", "fit", str(samples), "--degree", "auto", "--out", str(cal)]) == 0
    assert main(["calib", "check", str(cal), str(samples)]) == 0
    # a file written before the kind column still takes its kinds from --field
    old = tmp_path / "old.csv"
    old.write_text("\n".join(",".join(line.split(",")[:7]) for line in samples.read_text().splitlines()) + "\n")
    assert main(["calib", "fit", str(old), "--out", str(tmp_path / "old.toml")]) == 2
    assert "does not say its kind" in capsys.readouterr().err
