"""Issue 9: crash-safe recording. A real process killed with SIGKILL mid-run
leaves a log that reads back to its last complete record; a clean stop writes
a trailer with counters; bad sensor data is kept without making the log
unreadable."""

import math
import os
import signal
import subprocess
import sys
import time

import pytest

from onboard.errors import LogError
from onboard.logs.log_format import read_log
from onboard.runtime.recorder import Recorder

HEADER = {"type": "header", "t": 0.0, "version": 1, "field": "paper"}


def _read_all(path):
    recs, warning = [], None
    try:
        for r in read_log(path):
            recs.append(r)
    except LogError as e:
        warning = str(e)
    return recs, warning


def test_kill_9_loses_at_most_the_flush_interval(tmp_path):
    log = tmp_path / "killed.log"
    proc = subprocess.Popen([sys.executable, "-m", "onboard", "--hal", "sim://?seed=5&scenario=figure-8",
                             "--telemetry", "none", "--record", str(log), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 20_000):
            time.sleep(0.1)
        time.sleep(4.0)  # a few seconds of real-time loop after the first flush
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    recs, warning = _read_all(log)
    assert recs[0]["type"] == "header"
    assert recs[-1]["type"] != "recording"  # no trailer: it was killed
    if warning is not None:  # cut inside a record: everything before it reads back, and the reader says so
        assert "truncated" in warning
    landmarks = [r for r in recs if r["type"] == "landmarks"]
    assert landmarks, "nothing was flushed"
    # written up to within the flush interval (2 s) plus the OS's own delay of the kill
    assert len(landmarks) >= 30 * 3


def test_a_clean_stop_writes_a_trailer_with_counters(tmp_path):
    rec = Recorder(tmp_path / "clean.log", HEADER, max_queue=16)
    for k in range(10):
        rec.put({"type": "odometry", "t": 0.1 * k, "dx": 0.01, "dy": 0.0, "dtheta": 0.0})
    rec.close(t=1.0)
    recs, warning = _read_all(tmp_path / "clean.log")
    assert warning is None
    assert recs[-1] == {"type": "recording", "t": 1.0, "dropped": 0, "written": 10, "invalid": 0}


def test_bad_sensor_data_is_kept_as_invalid_records_and_the_log_reads_on(tmp_path):
    rec = Recorder(tmp_path / "bad.log", HEADER)
    rec.put({"type": "odometry", "t": 1.0, "dx": 0.01, "dy": 0.0, "dtheta": 0.0})
    rec.put({"type": "odometry", "t": 1.1, "dx": math.nan, "dy": 0.0, "dtheta": 0.0})
    rec.put("not a record")
    rec.put({"type": "landmarks", "t": 1.2, "observations": [{"landmark": "goal-blue", "bearing": "left"}]})
    rec.put({"type": "odometry", "t": 1.3, "dx": 0.02, "dy": 0.0, "dtheta": 0.0})
    rec.close(t=1.3)
    recs, warning = _read_all(tmp_path / "bad.log")
    assert warning is None
    kinds = [r["type"] for r in recs]
    assert kinds == ["header", "odometry", "invalid", "invalid", "invalid", "odometry", "recording"]
    assert "dx" in recs[2]["reason"] and recs[2]["t"] == 1.0  # the last good time
    assert recs[-1]["invalid"] == 3


def test_the_recorder_syncs_without_new_records(tmp_path, monkeypatch):
    """The flush is on a wall-clock interval: what was written is on disk within
    it even when no further record comes (and whatever the records' times say)."""
    rec = Recorder(tmp_path / "idle.log", HEADER, flush_every=0.2)
    synced = []
    original = rec.writer.flush
    monkeypatch.setattr(rec.writer, "flush", lambda: (synced.append(time.monotonic()), original()))
    rec.put({"type": "odometry", "t": 100.0, "dx": 0.0, "dy": 0.0, "dtheta": 0.0})
    rec.put({"type": "odometry", "t": 5.0, "dx": 0.0, "dy": 0.0, "dtheta": 0.0})  # a clock jump backwards
    time.sleep(0.8)
    assert synced, "never synced"
    rec.close()
    assert os.path.getsize(tmp_path / "idle.log") > 0


@pytest.mark.parametrize("t", [float("nan"), "soon", None])
def test_records_with_bad_times_become_invalid(tmp_path, t):
    rec = Recorder(tmp_path / "t.log", HEADER)
    rec.put({"type": "truth", "t": t, "x": 0, "y": 0, "theta": 0})
    rec.close()
    recs, warning = _read_all(tmp_path / "t.log")
    assert warning is None and recs[1]["type"] == "invalid"
