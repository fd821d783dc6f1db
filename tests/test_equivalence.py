"""One program on the robot and in every replay: a run recorded by the runtime,
replayed off-board through every tool path (the runtime's replay://, `legged-mcl
replay`, `replay --verify`, and the timeline that `view`, `export` and `plot`
draw from), gives the robot's estimates at every frame, bit for bit."""

import json
import re
import threading
import time

import numpy as np
import pytest

from conftest import record_run, replay_estimates
from onboard.logs.log_format import LogWriter, read_log
from tools.cli import main
from tools.viewer.timeline import log_timeline


def check_every_tool_path(log, live, tmp_path, capsys):
    """Every off-board replay of `log` reproduces the live estimates `live`
    ((t, x, y, theta) per sensor record)."""
    assert len(live) > 50
    assert replay_estimates(log) == live  # the runtime: --hal replay://LOG
    assert [(f["t"], f["x"], f["y"], f["theta"]) for f in log_timeline(log).frames] == live  # view, export, plot
    out = tmp_path / "est.jsonl"
    assert main(["replay", str(log), "--out", str(out)]) == 0  # no flags: the recorded settings
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [(d["t"], d["x"], d["y"], d["theta"]) for d in lines] == live
    capsys.readouterr()
    assert main(["replay", str(log), "--verify"]) == 0
    assert f"all {len(live)} estimates match" in capsys.readouterr().out


CASES = {
    "walk-engine odometry, kidnaps": (["--hal", "sim://?seed=11&scenario=figure-8&disturbance=kidnap&every=4"], ""),
    "leg odometry": (["--hal", "sim://?seed=6&scenario=figure-8"], '[runtime]\nodometry = "legs"\n'),
    "falls": (["--hal", "sim://?seed=3&scenario=figure-8&disturbance=fall&every=4&hold=2"], ""),
    "pick-ups": (["--hal", "sim://?seed=3&scenario=figure-8&disturbance=pickup&every=4&hold=2"], ""),
    "camera frames through vision": (["--hal", "sim://?seed=5&camera=frames&scenario=figure-8"], ""),
    "KLD-sampling": (["--hal", "sim://?seed=8&scenario=figure-8"], "[filter.kld]\nenabled = true\n"),
    "laser robot": (["--hal", "sim://?map=corridor&seed=2", "--task", "patrol"], ""),
}


@pytest.mark.parametrize("case", CASES)
def test_a_recorded_run_replays_bit_for_bit(case, tmp_path, capsys):
    argv, config = CASES[case]
    if config:
        (tmp_path / "robot.toml").write_text(config)
        argv = [*argv, "--config", str(tmp_path / "robot.toml")]
    log = tmp_path / "run.log"
    live, stats = record_run(argv, 240, log)
    assert stats["internal_errors"] == 0 and stats["bad_records"] == 0
    if case in ("falls", "pick-ups"):
        assert stats["paused_records"] > 0  # the safety pause was exercised
    check_every_tool_path(log, live.estimates, tmp_path, capsys)


def test_a_calibration_is_recorded_and_replayed(tmp_path, capsys, calibration):
    cal = tmp_path / "cal.toml"
    cal.write_text(calibration.to_toml())
    log = tmp_path / "run.log"
    live, _ = record_run(["--hal", "sim://?seed=4&scenario=figure-8", "--calibration", str(cal)], 240, log)
    cal.unlink()  # the log carries the calibration itself, not its path
    header = next(read_log(log))
    assert header["calibration"]["coefficients"] == list(calibration.coefficients)
    check_every_tool_path(log, live.estimates, tmp_path, capsys)


def test_a_condition_switched_over_the_control_channel_replays(tmp_path, capsys):
    from onboard.runtime.control import request
    from onboard.runtime.launcher import build, parse_launch

    keys = tmp_path / "keys"
    for name in ("robot", "laptop"):
        assert main(["keys", "--out", str(keys), "--name", name]) == 0
    (keys / "clients").mkdir()
    (keys / "clients" / "laptop.key").write_bytes((keys / "laptop.key").read_bytes())
    cfg = tmp_path / "robot.toml"
    cfg.write_text(f'[runtime]\ncontrol = "tcp://127.0.0.1:*"\ncontrol_secret_key = "{keys / "robot.key_secret"}"\n'
                   f'control_clients = "{keys / "clients"}"\n')
    log = tmp_path / "run.log"
    rt, _ = build(parse_launch(["--config", str(cfg), "--hal", "sim://?seed=9&scenario=figure-8", "--fast",
                                "--telemetry", "none", "--record", str(log)]))
    rt.estimates = []
    loop = threading.Thread(target=rt.run, kwargs={"cycles": 300}, daemon=True)
    loop.start()
    sent = []
    for cmd in ({"cmd": "set_condition", "condition": "none"}, {"cmd": "set_pose", "x": 0.5, "y": 0.2, "theta": 1.0},
                {"cmd": "set_condition", "condition": "all"}):
        while rt.cycles < 80 * (len(sent) + 1):
            time.sleep(0.005)
        sent.append(request(rt.control.endpoint, cmd, keys / "robot.key", keys / "laptop.key_secret", timeout=5))
    loop.join(60)
    rt.close()
    assert sent == [{"ok": True}] * 3
    controls = [r for r in read_log(log) if r["type"] == "control"]
    assert [c["cmd"] for c in controls] == ["set_condition", "set_pose", "set_condition"]
    check_every_tool_path(log, rt.estimates, tmp_path, capsys)


def test_a_soak_run_with_faults_replays(tmp_path, capsys):
    from tools.commands.faults import RECORDING_FAULTS, parse_spec
    from tools.commands.soak import Soak

    log = tmp_path / "soak.log"
    # every fault but the full disk: a recording cut back by one is not the robot's run, and says so
    # (docs/log-format.md, `gap`; tests/test_recording.py); whether the seeded schedule draws one
    # depends on the path the robot walks, which depends on the filter
    faults = {k: v for k, v in parse_spec("all").items() if k not in RECORDING_FAULTS}
    soak = Soak(0.2, faults, fast=True, seed=1, record=str(log))
    soak.runtime.estimates = []
    r = soak.run()
    assert r["faults_total"] > 5 and r["records_lost"] == 0
    assert r["bad_records"] > 0  # the faults reached the filter
    assert next(read_log(log))["calibration"] is not None  # the soak's fitted calibration is in the header
    check_every_tool_path(log, soak.runtime.estimates, tmp_path, capsys)


def test_verify_names_the_first_record_where_the_replay_parts(tmp_path, capsys):
    log = tmp_path / "run.log"
    record_run(["--hal", "sim://?seed=2&scenario=figure-8"], 90, log)
    records = list(read_log(log))
    estimates = [i for i, r in enumerate(records) if r["type"] == "estimate"]
    k = estimates[40]
    records[k] = dict(records[k], x=records[k]["x"] + 1e-12)  # the least change a byte-exact check must see
    bad = tmp_path / "tampered.log"
    with LogWriter(bad) as w:
        for r in records:
            w.write(r)
    capsys.readouterr()
    assert main(["replay", str(bad), "--verify"]) == 1
    out = capsys.readouterr().out
    assert f"record {k}" in out and "after 40 matching estimates" in out and "robot (x" in out and "replay (x" in out


def test_verify_needs_a_runtime_recording(tmp_path, capsys):
    log = tmp_path / "sim.log"
    assert main(["sim", "--seconds", "2", "--record", str(log)]) == 0
    assert main(["replay", str(log), "--verify"]) == 2
    assert "no estimate records" in capsys.readouterr().err


def test_the_header_records_the_run(tmp_path):
    log = tmp_path / "run.log"
    record_run(["--hal", "sim://?seed=2&scenario=figure-8", "--seed", "7"], 5, log)
    h = next(read_log(log))
    assert h["localizer_seed"] == 7 and h["particles"] == 400
    assert h["condition"] == "hst" and "no distance calibration" in h["notes"][0]  # without a calibration: no distances
    assert isinstance(h["colour_table"], bytes) and h["robot"]["runtime"]["odometry"] == "walk-engine"
    assert h["package_version"] and isinstance(h["field"], dict)


def test_replay_options_override_the_recording(tmp_path, capsys):
    log = tmp_path / "run.log"
    live, _ = record_run(["--hal", "sim://?seed=2&scenario=figure-8"], 120, log)
    out = tmp_path / "other.jsonl"
    assert main(["replay", str(log), "--seed", "5", "--out", str(out)]) == 0
    other = [(d["t"], d["x"], d["y"], d["theta"]) for d in map(json.loads, out.read_text().splitlines())]
    assert len(other) == len(live.estimates) and other != live.estimates
    assert main(["replay", str(log), "--verify", "--seed", "5"]) == 2  # verify checks the recorded run only


@pytest.mark.parametrize("hal, seconds, extra", [
    ("sim://?seed=3", 6, ()),  # the legged robot, landmark observations
    ("sim://?seed=3&camera=frames", 2, ()),  # camera frames through vision
    ("sim://?map=corridor&seed=2", 6, ("--task", "patrol")),  # the laser robot
], ids=["landmarks", "frames", "laser"])
def test_a_robots_log_verifies_where_numpy_and_blas_take_other_simd_paths(tmp_path, hal, seconds, extra):
    """The robot's process and the replay's pin numpy and BLAS to their baseline kernels
    (onboard.pinned_kernels): a log recorded as the robot runs verifies bit for bit in a
    process told to take other paths, as on another machine of the architecture. (Without
    the pin, numpy's AVX-512 exp and arctan2 round otherwise, and the replay parted at the
    first frame on this project's machine.)"""
    import os
    import subprocess
    import sys

    import numpy._core._multiarray_umath as umath

    log = tmp_path / "robot.log"
    robot_env = {k: v for k, v in os.environ.items() if not k.startswith(("NPY_", "OPENBLAS_CORETYPE"))}
    res = subprocess.run([sys.executable, "-m", "onboard", "--hal", hal, "--fast", "--quiet", "--seconds",
                          str(seconds), "--telemetry", "none", "--record", str(log), *extra], env=robot_env,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    for switch in ("X86_V3", " ".join(umath.__cpu_dispatch__)):  # the switch, and every target off
        other = dict(robot_env, NPY_DISABLE_CPU_FEATURES=switch, OPENBLAS_CORETYPE="Haswell")
        res = subprocess.run([sys.executable, "-m", "tools.cli", "replay", str(log), "--verify"], env=other,
                             capture_output=True, text=True)
        assert res.returncode == 0 and re.search(r"verified: all \d\d+ estimates match", res.stdout), \
            res.stdout + res.stderr


def _other_libm(monkeypatch):
    """Another machine's arithmetic, emulated: numpy's exp rounds one ulp up (as another
    libm or SIMD kernel may), everywhere the filter calls it."""
    exp = np.exp

    def other_exp(x, *args, **kwargs):
        return np.nextafter(exp(x, *args, **kwargs), np.inf)

    monkeypatch.setattr(np, "exp", other_exp)


@pytest.mark.parametrize("hal, extra, cycles", [("sim://?seed=3", (), 450), ("sim://?seed=3&camera=frames", (), 150),
                                                ("sim://?map=corridor&seed=2", ("--task", "patrol"), 450)],
                         ids=["landmarks", "frames", "laser"])
def test_a_replay_on_other_arithmetic_resynchronizes_from_the_snapshots(tmp_path, capsys, monkeypatch, hal, extra,
                                                                        cycles):
    """Bit for bit cannot hold on other arithmetic (an ARM robot's log on a laptop): the
    replay parts at once. Re-synchronized from the robot's particle snapshots every second,
    every estimate stays within the tolerance, and the report gives the largest deviation."""
    log = tmp_path / "robot.log"
    record_run(["--hal", hal, *extra], cycles, log)
    assert main(["replay", str(log), "--verify"]) == 0  # the same arithmetic: bit for bit
    capsys.readouterr()
    _other_libm(monkeypatch)
    assert main(["replay", str(log), "--verify"]) == 1  # the header says the same machine: held to bit for bit
    assert "parts from the robot" in capsys.readouterr().out
    assert main(["replay", str(log), "--verify", "--resync"]) == 0
    out = capsys.readouterr().out
    m = re.search(r"re-synchronized from (\d+) particle snapshots; largest deviation ([\d.]+) cm", out)
    assert m and int(m.group(1)) >= cycles // 30 - 1 and float(m.group(2)) < 5.0, out
    assert "verified within the tolerance" in out, out
    # a header from another machine chooses the re-synchronized check by itself, and says why
    import onboard.runtime.machine as machine

    real = machine.fingerprint
    monkeypatch.setattr(machine, "fingerprint", lambda: dict(real(), arch="aarch64"))
    assert main(["replay", str(log), "--verify"]) == 0
    assert "other arithmetic than the robot's (arch: 'x86_64' -> 'aarch64')" in capsys.readouterr().out.replace(
        real()["arch"], "x86_64")


def test_snapshots_cost_what_the_docs_say_and_bad_ones_are_refused(tmp_path):
    """About 13 kB a second at 400 particles (docs/log-format.md); a snapshot that is not one
    is refused naming its field, and the set is left as it was."""
    import msgpack

    log = tmp_path / "robot.log"
    record_run(["--hal", "sim://?seed=3"], 300, log)
    snaps = [r for r in read_log(log) if r["type"] == "particles"]
    assert len(snaps) == 10
    size = np.mean([len(msgpack.packb(r, use_bin_type=True)) for r in snaps])
    assert 12_000 < size < 14_000
    from onboard.landmarks.field import load_field
    from onboard.landmarks.config import FilterConfig
    from onboard.landmarks.localizer import Localizer

    loc = Localizer(load_field(), FilterConfig(particles=400))
    before = loc.pf.pose.copy()
    for bad in ({**snaps[0]["state"], "n": 401}, {**snaps[0]["state"], "pose": b"\x00" * 8},
                {**snaps[0]["state"], "rng": {"bit_generator": "MT19937"}}, {**snaps[0]["state"], "fit": "x"}):
        with pytest.raises(ValueError, match="'(n|pose|rng|fit)"):
            loc.restore(bad)
        assert np.array_equal(loc.pf.pose, before)
    loc.restore(snaps[-1]["state"])
    assert loc.pf.n == 400 and not np.array_equal(loc.pf.pose, before)
