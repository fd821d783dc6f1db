"""The CLI end to end: sim -> record -> replay, determinism, bad logs, bench, demo."""

import json
import re

import numpy as np
import subprocess
import sys

import msgpack
import pytest

from onboard.logs.log_format import read_log
from tools.cli import main


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "run.log"
    assert main(["sim", "--scenario", "figure-8", "--seconds", "20", "--seed", "3", "--record", str(path),
                 "--disturbance", "kidnap", "--every", "10"]) == 0
    return path


def test_sim_writes_a_valid_log(sim_log):
    recs = list(read_log(sim_log))
    assert recs[0]["type"] == "header" and recs[0]["source"] == "sim" and isinstance(recs[0]["field"], dict)
    kinds = {r["type"] for r in recs}
    assert {"odometry", "truth", "landmarks", "disturbance"} <= kinds
    assert sum(r["type"] == "landmarks" for r in recs) == 600
    ts = [r["t"] for r in recs]
    assert ts == sorted(ts)


def test_replay_round_trip_and_determinism(sim_log, tmp_path, capsys):
    a, b, c = tmp_path / "a.jsonl", tmp_path / "b.jsonl", tmp_path / "c.jsonl"
    assert main(["replay", str(sim_log), "--out", str(a), "--seed", "5", "--condition", "hst"]) == 0
    out = capsys.readouterr().out
    assert "600 frames" in out and "position error mean" in out
    assert main(["replay", str(sim_log), "--out", str(b), "--seed", "5", "--condition", "hst"]) == 0
    assert main(["replay", str(sim_log), "--out", str(c), "--seed", "6", "--condition", "hst"]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    lines = [json.loads(x) for x in a.read_text().splitlines()]
    assert len(lines) == 600 and set(lines[0]) == {"t", "x", "y", "theta", "confidence", "covariance"}
    assert all(0.0 <= x["confidence"] <= 1.0 for x in lines)
    cov = np.array([x["covariance"] for x in lines]).reshape(-1, 3, 3)  # AMCL's PoseWithCovariance, planar
    assert np.allclose(cov, cov.transpose(0, 2, 1)) and (np.linalg.eigvalsh(cov) >= -1e-12).all()
    assert np.median(np.sqrt(cov[:, 0, 0])) < 0.5  # metres: a localized robot's spread


def test_replay_with_calibration_and_config(sim_log, tmp_path, calibration, capsys):
    cal = tmp_path / "cal.toml"
    cal.write_text(calibration.to_toml())
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[filter]\nparticles = 150\n")
    out = tmp_path / "e.jsonl"
    assert main(["replay", str(sim_log), "--calibration", str(cal), "--config", str(cfg), "--out", str(out)]) == 0
    assert "condition all, 150 particles" in capsys.readouterr().out


def _records(path):
    return list(read_log(path))


def _write(path, records):
    with open(path, "wb") as f:
        for r in records:
            f.write(msgpack.packb(r))


@pytest.mark.parametrize(
    "damage, message",
    [
        ("truncate", "truncated: record"),
        ("wrong-type", "field 'dx' must be a number"),
        ("nan", "field 'theta' is not finite"),
        ("unknown-field", "unknown field 'atlantis'"),
    ],
)
def test_bad_log_one_line_error_keeps_estimates(sim_log, tmp_path, capsys, damage, message):
    recs = _records(sim_log)
    bad = tmp_path / "bad.log"
    cut = 1200  # a record well into the run
    if damage == "truncate":
        _write(bad, recs)
        data = bad.read_bytes()
        bad.write_bytes(data[: len(data) * 2 // 3])
    elif damage == "wrong-type":
        i = next(k for k in range(cut, len(recs)) if recs[k]["type"] == "odometry")
        recs[i]["dx"] = "0.1"
        _write(bad, recs)
    elif damage == "nan":
        i = next(k for k in range(cut, len(recs)) if recs[k]["type"] == "truth")
        recs[i]["theta"] = float("nan")
        _write(bad, recs)
    else:
        recs[0]["field"] = "atlantis"
        _write(bad, recs)
    out = tmp_path / "est.jsonl"
    out.write_text("a user's file\n")
    if damage == "unknown-field":  # no usable header: an error, and the existing output untouched
        assert main(["replay", str(bad), "--out", str(out), "--force"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
        assert out.read_text() == "a user's file\n"
        return
    # damage after the header: every complete valid record used, one warning line, exit 0
    assert main(["replay", str(bad), "--out", str(out), "--force"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: ") and message in err[0] and "Traceback" not in err[0]
    kept = out.read_text().splitlines()
    frames = sum(r["type"] == "landmarks" for r in recs)
    if damage == "truncate":
        assert 100 < len(kept) < frames
    else:  # one bad record skipped: every frame still there
        assert len(kept) == frames and "1 bad record(s) skipped" in err[0]
    assert all(json.loads(x) for x in kept)


def test_unknown_landmark_ids_are_counted_not_fatal(sim_log, tmp_path, capsys):
    recs = _records(sim_log)
    for r in recs:
        if r["type"] == "landmarks":
            r["observations"].append({"landmark": "ufo", "bearing": 0.0, "distance": 1.0, "confidence": 1.0})
    path = tmp_path / "ufo.log"
    _write(path, recs)
    assert main(["replay", str(path)]) == 0
    assert "(600 rejected)" in capsys.readouterr().out


def test_user_errors_are_one_line(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "none.log")]) == 2
    assert main(["replay", str(tmp_path / "none.log"), "--config", str(tmp_path / "no.toml")]) == 2
    assert main(["sim", "--seconds", "-1", "--record", str(tmp_path / "x.log")]) == 2
    assert main(["sim", "--seconds", "1", "--record", str(tmp_path / "nodir" / "x.log")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("legged-mcl ") for line in err)


def test_bench_cycles_and_timing(capsys):
    assert main(["bench", "--cycles", "50", "--particles", "100"]) == 0
    assert main(["bench", "--counts", "100,200", "--repeat", "30"]) == 0
    out = capsys.readouterr().out
    assert "median us" in out and "growth:" in out


def test_bench_runs_a_written_input_and_refuses_a_bad_one(tmp_path, capsys):
    from tools.commands.bench_inputs import write_bench_input

    path = tmp_path / "input.msgpack"
    assert write_bench_input(path, seconds=1.0) == 30
    assert main(["bench", "--cycles", "45", "--input", str(path)]) == 0  # wraps around the 30 cycles
    (tmp_path / "bad.msgpack").write_bytes(b"\x93\x01\x02")
    assert main(["bench", "--cycles", "5", "--input", str(tmp_path / "bad.msgpack")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a bench input" in err[0]


@pytest.mark.slow  # 200 s of callgrind and a soak: a third of the default suite's time on one worker
def test_bench_budget_quick_prints_a_table_that_parses(capsys):
    """`bench --budget --quick` (short inputs): every budget row, counted where valgrind is
    installed, with its budget, margin, wall clock and a result."""
    from tools.commands.bench_budget import parse_table
    from tools.commands.bench_inputs import real_frames
    from tools.instruction_counts import available

    assert main(["bench", "--budget", "--quick"]) in (0, 1)  # 1: a figure over its budget
    rows = parse_table(capsys.readouterr().out)
    real = real_frames() is not None  # the real frames' three rows where ../shared/data/aibo is
    assert len(rows) == 5 + 3 * real and all(r["result"] in ("PASS", "FAIL", "UNCOUNTED") for r in rows.values())
    filt = next(r for name, r in rows.items() if name.startswith("filter cycle, 400 particles"))
    memory = next(r for name, r in rows.items() if name.startswith("peak resident memory of that loop"))
    assert filt["budget"] == "1.20 M" and memory["budget"] == "40.00 MB" and memory["counted"].endswith(" MB")
    if real:
        worst = rows["vision, one real cluttered 208x160 frame (worst frame)"]
        assert worst["budget"] == "4.00 M" and "real camera frame" in " ".join(rows)
    assert filt["wall clock (median)"].endswith(" ms")
    if available():
        assert all(r["result"] != "UNCOUNTED" for r in rows.values())
        assert 0.2 < float(filt["counted"].split()[0]) < 3.0  # M instructions: a count, not a placeholder


def test_demo_runs_and_reports(capsys):
    assert main(["demo", "--seconds", "40", "--every", "15"]) == 0
    out = capsys.readouterr().out
    assert "disturbance: collision" in out and "disturbance: kidnap" in out
    assert "position error mean" in out


def test_console_script_and_module_entry(tmp_path):
    res = subprocess.run([sys.executable, "-m", "tools.cli", "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and "legged-mcl" in res.stdout
    res = subprocess.run([sys.executable, "-m", "tools.cli", "replay", str(tmp_path / "x.log")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_replay_named_field_and_stdout(sim_log, tmp_path, capsys):
    recs = _records(sim_log)
    recs[0]["field"] = "paper"  # a shipped field by name instead of inline
    path = tmp_path / "named.log"
    _write(path, recs)
    assert main(["replay", str(path), "--out", "-", "--field", "paper"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert len(lines) == 600 and all(json.loads(x)["t"] > 0 for x in lines)
    assert "600 frames" in captured.err  # the summary goes to stderr when estimates go to stdout
    assert main(["replay", str(path)]) == 0


def test_python_m_onboard_runs_records_and_replays(tmp_path):
    """The robot's entry point without pip: a fast sim run recorded, then replayed
    from the recording with the same estimates at the end."""
    log = tmp_path / "live.log"
    live = subprocess.run([sys.executable, "-m", "onboard", "--hal", "sim://?seed=4", "--task", "points", "--fast",
                           "--cycles", "150", "--telemetry", "none", "--record", str(log), "--quiet"],
                          capture_output=True, text=True)
    assert live.returncode == 0, live.stderr
    assert "no distance calibration" in live.stderr  # the default robot file has none: said once
    replay = subprocess.run([sys.executable, "-m", "onboard", "--hal", f"replay://{log}", "--fast", "--telemetry",
                             "none", "--quiet"], capture_output=True, text=True)
    assert replay.returncode == 0, replay.stderr
    pose = lambda out: out.split("pose ")[1].split(" (conf")[0]  # noqa: E731
    assert pose(live.stdout) == pose(replay.stdout)
    assert sum(r["type"] == "landmarks" for r in read_log(log)) == 150


def test_run_errors_are_one_line(tmp_path, capsys):
    assert main(["run", "--hal", "warp://x", "--cycles", "1"]) == 2
    assert main(["run", "--hal", "sim://?seed=x", "--cycles", "1"]) == 2
    assert main(["run", "--hal", "sim://", "--cycles", "0"]) == 2
    assert main(["run", "--hal", f"replay://{tmp_path / 'missing.log'}", "--cycles", "1"]) == 2
    bad = tmp_path / "robot.toml"
    bad.write_text("[runtime]\ntask = 'dance'\n")
    assert main(["run", "--config", str(bad), "--cycles", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("legged-mcl run: error: ") for line in err)
    res = subprocess.run([sys.executable, "-m", "onboard", "--hal", "serial:///dev/nonexistent-tty"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.startswith("onboard: error: ") and "Traceback" not in res.stderr


def _robot_publishing(seconds):
    """A robot process publishing telemetry on a free port, started and heard once
    (its imports take seconds on a loaded machine): (process, port)."""
    import socket
    import time

    import zmq

    with socket.socket() as s:  # a free port for the robot's PUB socket
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    robot = subprocess.Popen([sys.executable, "-m", "onboard", "--hal", "sim://?seed=1", "--seconds", str(seconds),
                              "--telemetry", f"tcp://127.0.0.1:{port}", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(f"tcp://127.0.0.1:{port}")
    deadline = time.monotonic() + 60
    while not sub.poll(100) and time.monotonic() < deadline and robot.poll() is None:
        pass
    heard = sub.poll(0)
    sub.close(0)
    if not heard:
        robot.kill()
        pytest.fail("the robot process published nothing within 60 s")
    return robot, port


def test_listen_prints_a_live_summary(tmp_path):
    """`legged-mcl listen` against a running robot process."""
    robot, port = _robot_publishing(60)
    try:
        res = subprocess.run([sys.executable, "-m", "tools.cli", "listen", f"tcp://127.0.0.1:{port}",
                              "--seconds", "3"], capture_output=True, text=True, timeout=60)
    finally:
        robot.terminate()
        robot.wait(timeout=10)
    assert res.returncode == 0, res.stderr
    last = res.stdout.strip().splitlines()[-1]
    assert "pose " in last and "cycle " in last and "pose=" in last and "stats=" in last and "bad" not in last
    assert not last.startswith("STALE")


def test_listen_marks_a_robot_that_went_silent_stale():
    import os

    robot, port = _robot_publishing(60)
    listen = subprocess.Popen([sys.executable, "-m", "tools.cli", "listen", f"tcp://127.0.0.1:{port}", "--seconds",
                               "60", "--every", "0.5", "--stale", "1.5"], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines = []
    try:
        for line in listen.stdout:  # it hears the robot, the robot stops, it says so
            lines.append(line.rstrip("\n"))
            if "pose " in line and not line.startswith("STALE") and robot.poll() is None:
                robot.terminate()
            if line.startswith("STALE: no pose for "):
                break
    finally:
        robot.kill()
        robot.wait(timeout=10)
        listen.kill()
        listen.wait(timeout=10)
    out = "\n".join(lines)
    live = [i for i, line in enumerate(lines) if "pose " in line and not line.startswith("STALE")]
    assert live, out  # it heard the robot ...
    assert lines[-1].startswith("STALE: no pose for ") and "pose " in lines[-1], out  # ... and says when it stopped


def test_bench_blobs_times_both_merge_paths(capsys):
    assert main(["bench", "--blobs"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.split()[:1] in (["3"], ["32"])]
    assert [r[0] for r in rows] == ["3", "32"] and all(r[-1] == "yes" for r in rows)
    assert int(rows[0][1]) <= 64 < int(rows[1][1])  # one input on each side of SEQUENTIAL_RUNS


def test_bench_loop_and_legs(capsys):
    assert main(["bench", "--loop", "--loop-cycles", "60"]) == 0
    assert main(["bench", "--legs"]) == 0
    out = capsys.readouterr().out
    assert "peak resident memory" in out and "overruns at 30 Hz" in out
    assert "joints + paw contacts" in out and "walk engine (commands)" in out


def test_frames_logs_through_the_cli(tmp_path, capsys):
    """sim --camera frames -> calib from-log (vision measures the distances) -> replay."""
    log, csv, cal = tmp_path / "f.log", tmp_path / "f.csv", tmp_path / "f.toml"
    assert main(["sim", "--scenario", "random-walk", "--seconds", "10", "--camera", "frames", "--record", str(log)]) == 0
    assert sum(r["type"] == "frame" for r in read_log(log)) == 300
    assert main(["calib", "from-log", str(log), "--out", str(csv)]) == 0
    assert main(["calib", "fit", str(csv), "--degree", "auto", "--out", str(cal)]) == 0  # 10 s: auto, a curve it can fit
    assert main(["replay", str(log), "--calibration", str(cal), "--out", str(tmp_path / "e.jsonl")]) == 0
    assert len((tmp_path / "e.jsonl").read_text().splitlines()) == 300
    assert "rendered camera images" in capsys.readouterr().out


def test_bench_scan(capsys):
    assert main(["bench", "--scan"]) == 0
    out = capsys.readouterr().out
    assert "10000 x 60:" in out and "ns per particle-beam" in out


def test_replay_scores_each_estimate_against_the_truth_of_its_own_time(tmp_path, field, capsys):
    """A joint controller sends the truth after the frame's observations (the fake one does,
    as a motion-capture bridge may): the printed errors used the previous cycle's truth,
    several times too large against a score by time."""
    import math

    from onboard.logs.log_format import read_log
    from tools.commands.fake_controller import FakeController

    log = tmp_path / "run.log"
    with FakeController(field, seed=2, pose=(-1.0, 0.3, 0.2)) as fake:
        assert main(["run", "--hal", f"serial://{fake.device}", "--cycles", "150", "--telemetry", "none",
                     "--task", "figure-8", "--quiet", "--record", str(log)]) == 0
    records = list(read_log(log))
    truth = {r["t"]: (r["x"], r["y"]) for r in records if r["type"] == "truth"}
    by_time = [math.hypot(r["x"] - truth[r["t"]][0], r["y"] - truth[r["t"]][1])
               for r in records if r["type"] == "estimate" and r["t"] in truth]
    assert len(by_time) > 100
    capsys.readouterr()
    assert main(["replay", str(log)]) == 0
    m = re.search(r"position error mean ([\d.]+) cm", capsys.readouterr().out)
    assert m and abs(float(m.group(1)) - 100 * np.mean(by_time)) < 0.051, (m and m.group(1), 100 * np.mean(by_time))
