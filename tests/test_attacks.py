"""The adversarial suite (issue 16): what an attacker on the network or an unlucky
user did to the runtime and the commands, each reproduced and shown harmless.
docs/reliability.md's threat table names the test for each threat."""

import math

import numpy as np
import pytest
from conftest import FakeClock, driver_of

from hal.base import Backend
from hal.combined import CombinedBackend
from onboard.behaviour.behaviour import BehaviourConfig
from onboard.landmarks.config import FilterConfig
from onboard.landmarks.localizer import Localizer
from onboard.logs.log_format import LogWriter, read_log
from onboard.runtime.config import RuntimeConfig
from onboard.runtime.loop import Outputs, Runtime
from onboard.vision.detector import frame_record
from tools.cli import main

INF = float("inf")


class ListBackend(Backend):
    """Delivers `polls` (a list of record lists), then nothing; records walk commands."""

    def __init__(self, polls):
        self.polls, self.k, self.commands, self.heads = list(polls), 0, [], []

    def poll(self):
        self.k += 1
        return self.polls[self.k - 1] if self.k <= len(self.polls) else []

    def walk(self, vx, vy, vtheta):
        self.commands.append((vx, vy, vtheta))

    def head(self, pan, tilt=0.0):
        self.heads.append(pan)


def _runtime(field, backend, task="figure-8", seed=3):
    clock = FakeClock()
    return Runtime(backend, driver_of(Localizer(field, FilterConfig(), seed=seed)), RuntimeConfig(task=task, telemetry=""),
                   BehaviourConfig(), Outputs(), clock=clock, sleep=clock.sleep)


def _frame(t, **changes):
    return dict(frame_record(t, np.full((160, 208, 3), 90, np.uint8), 0.0, 0.0), **changes)


# -- 2. a camera frame with pan, tilt or width out of range ---------------------------

@pytest.mark.parametrize("changes", [{"pan": INF}, {"tilt": -INF}, {"pan": 1e300}, {"width": INF},
                                     {"width": 10**30}, {"height": -3}])
def test_a_frame_out_of_range_is_one_bad_record(field, changes):
    backend = ListBackend([[_frame(0.1, **changes), {"type": "odometry", "t": 0.1, "dx": 0.01, "dy": 0.0, "dtheta": 0.0}]])
    rt = _runtime(field, backend)
    stats = rt.run(cycles=3)
    assert stats["bad_records"] == 1 and stats["internal_errors"] == 0 and rt.loc.stats.odometry == 1


class RaisingCamera(Backend):
    def poll(self):
        raise OverflowError("cannot convert float infinity to integer")


def test_a_failing_camera_backend_does_not_lose_the_joints_records():
    joints = ListBackend([[{"type": "odometry", "t": 0.1, "dx": 0.01, "dy": 0.0, "dtheta": 0.0}]])
    both = CombinedBackend(joints, RaisingCamera())
    assert [r["type"] for r in both.poll()] == ["odometry"]
    assert both.status()["camera_errors"] == 1


@pytest.fixture(scope="module")
def poisoned_log(tmp_path_factory):
    """A 3 s simulated log with one frame whose pan is inf, and one odometry record of 1.7e308 m."""
    d = tmp_path_factory.mktemp("poison")
    clean = d / "clean.log"
    assert main(["sim", "--seconds", "3", "--seed", "2", "--record", str(clean)]) == 0
    recs = list(read_log(clean))
    bad = d / "poisoned.log"
    with LogWriter(bad) as w:
        for k, rec in enumerate(recs):
            w.write(rec)
            if k == 20:
                w.write(_frame(rec["t"], pan=INF))
                w.write({"type": "odometry", "t": rec["t"], "dx": 1.7e308, "dy": 1.7e308, "dtheta": 0.0})
    return bad


def test_every_command_reads_a_poisoned_log(poisoned_log, tmp_path, capsys):
    out = tmp_path / "est.jsonl"
    assert main(["replay", str(poisoned_log), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning: " in err and "2 bad record(s) skipped (the first: " in err and "record 21 (frame" in err
    lines = out.read_text().splitlines()
    assert len(lines) == 90 and "NaN" not in out.read_text() and "Infinity" not in out.read_text()
    assert main(["export", str(poisoned_log), "--mcap", str(tmp_path / "x.mcap")]) == 0
    assert main(["run", "--hal", f"replay://{poisoned_log}", "--fast", "--telemetry", "none"]) == 0
    from tools.viewer.timeline import log_timeline

    timeline = log_timeline(str(poisoned_log))
    assert timeline is not None


# -- 3. an odometry step the robot cannot make ------------------------------------------

def test_a_huge_odometry_step_is_refused_and_no_nan_command_leaves(field):
    huge = {"type": "odometry", "t": 0.1, "dx": 1.7e308, "dy": 1.7e308, "dtheta": 0.0}
    backend = ListBackend([[huge]] + [[{"type": "landmarks", "t": 0.1 + k / 30, "observations": [
        {"landmark": "goal-yellow", "bearing": 0.1, "distance": 2.0}]}] for k in range(30)])
    rt = _runtime(field, backend)
    stats = rt.run(cycles=31)
    assert stats["bad_records"] == 1 and rt.loc.stats.odometry == 0
    assert np.isfinite(rt.loc.pf.pose).all()
    assert all(math.isfinite(v) for c in backend.commands for v in c)


def test_the_step_bound_is_configured(field):
    step = {"type": "odometry", "t": 0.1, "dx": 0.3, "dy": 0.0, "dtheta": 0.0}
    from onboard.runtime.driver import Driver

    loose = Driver(Localizer(field, FilterConfig(), seed=1))
    tight = Driver(Localizer(field, FilterConfig(), seed=1), max_step=0.2)
    loose.feed(step), tight.feed(step)
    assert loose.bad_records == 0 and tight.bad_records == 1


def test_a_non_finite_particle_set_is_reset_and_counted(field):
    from onboard.runtime.driver import Driver

    d = Driver(Localizer(field, FilterConfig(), seed=1))
    d.loc.pf.pose[0, :5] = np.nan  # what no bounded input should cause; if a bug does, the robot recovers
    d.feed({"type": "landmarks", "t": 0.1, "observations": [{"landmark": "goal-yellow", "bearing": 0.1}]})
    assert d.nonfinite_resets == 1 and np.isfinite(d.loc.pf.pose).all() and math.isfinite(d.estimate.x)


def test_a_non_finite_command_never_reaches_the_motors(field):
    backend = ListBackend([])
    rt = _runtime(field, backend)
    rt.task.command = lambda pose: (math.nan, math.nan, 1.5)  # a bug in a task
    rt.run(cycles=2)
    assert backend.commands == [(0.0, 0.0, 0.0)] * 2 and rt.stats()["nonfinite_commands"] == 2


# -- 1. telemetry: a subscription flood, a connection flood ---------------------------

def _serve_for(tel, seconds, sub=None):
    """The loop's telemetry work for `seconds` at 30 Hz: (longest serve() in s, pose messages a subscriber got)."""
    import time

    got, worst, end = 0, 0.0, time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        tel.serve()
        worst = max(worst, time.perf_counter() - t0)
        tel.publish("pose", {"x": 1.0}, 0.0)
        while sub is not None and sub.poll(0):
            sub.recv_multipart()
            got += 1
        time.sleep(1 / 30)
    return worst, got


def _subscriber(tel, topic=b"pose"):
    import zmq

    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(tel.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, topic)
    return sub


def _from(address, tel):
    """tel's endpoint, connected to from another loopback address (a second machine, as ZMQ sees it)."""
    return f"tcp://{address}:0;127.0.0.1:{tel.endpoint.rsplit(':', 1)[1]}"


def test_a_subscription_flood_grows_nothing_and_slows_nothing():
    from onboard.runtime.loop import resident_mb
    from onboard.runtime.telemetry import Telemetry
    from tools.commands.attacks import launch

    tel = Telemetry("tcp://127.0.0.1:*")
    sub = _subscriber(tel)
    _serve_for(tel, 0.5, sub)
    before = resident_mb()
    attacker = launch("subscription-flood", _from("127.0.0.2", tel), 4)
    worst, got = _serve_for(tel, 4, sub)
    attacker.wait()
    grown = resident_mb() - before
    c = tel.counters()
    sub.close(0)
    tel.close()
    assert grown < 8, f"the runtime grew {grown:.1f} MB under the flood"
    assert worst < 0.01, f"one serve() took {worst * 1e3:.1f} ms"
    assert c["telemetry_floods"] >= 1 and c["telemetry_banned"] == 1  # the attacker's address, not ours
    assert got >= 0.8 * 4 * 30  # the honest subscriber (another address) kept getting its poses


def test_a_connection_flood_is_held_to_the_limit():
    import os

    from onboard.runtime.telemetry import Telemetry
    from tools.commands.attacks import launch

    tel = Telemetry("tcp://127.0.0.1:*", max_subscribers=8)
    fds_before = len(os.listdir("/proc/self/fd"))
    attacker = launch("connection-flood", tel.endpoint, 5)
    _serve_for(tel, 3.5)  # the idle ones are dropped after the handshake timeout (2 s)
    held = tel.counters()["telemetry_connections"]
    fds = len(os.listdir("/proc/self/fd")) - fds_before
    attacker.wait()
    late = _subscriber(tel)
    worst, got = _serve_for(tel, 2.0, late)
    c = tel.counters()
    late.close(0)
    tel.close()
    assert held <= 8 + 1 and fds <= 12, f"{held} connections, {fds} more descriptors under the flood"
    assert c["telemetry_refused_connections"] >= 30
    assert got > 10  # once the flood ends, a subscriber gets in


# -- 5. the zmq:// camera: oversize, multipart, silent -------------------------------

@pytest.mark.parametrize("attack", ["camera-oversize", "camera-multipart"])
def test_a_hostile_camera_publisher_costs_no_memory_and_the_camera_comes_back(attack):
    import socket
    import time

    from hal.devices.zmq_camera_backend import ZmqCameraBackend
    from onboard.runtime.loop import resident_mb
    from tools.commands.attacks import launch

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cam = ZmqCameraBackend(f"tcp://127.0.0.1:{port}", silence=1.0)
    before = resident_mb()
    attacker = launch(attack, f"tcp://127.0.0.1:{port}", 6)  # 3 s of bad messages, then 3 s of good frames
    frames = []
    end = time.monotonic() + 6.5
    while time.monotonic() < end:
        frames += cam.poll()  # never blocks, whatever arrives
        time.sleep(1 / 30)
    attacker.wait()
    after = resident_mb() - before
    st = cam.status()
    cam.close()
    # a multipart burst costs its size while libzmq holds it (docs/reliability.md); after, nothing stays
    assert after < 10, f"{after:.0f} MB more after the {attack} attack"
    assert len(frames) > 10, f"the camera did not come back: {st}"
    if attack == "camera-multipart":
        assert st["camera_multipart"] >= 1
    else:
        assert st["camera_reconnects"] >= 1


def test_a_silent_camera_is_reported():
    import time

    from hal.devices.zmq_camera_backend import ZmqCameraBackend

    cam = ZmqCameraBackend("tcp://127.0.0.1:9", silence=0.3)  # nobody publishes there
    time.sleep(1.0)
    st = cam.status()
    cam.close()
    assert st["camera_silent_s"] >= 0.9 and st["camera_reconnects"] >= 1 and cam.poll() == []


# -- 4. a full disk while recording -----------------------------------------------------

from tools.commands.faults import DiskFull  # noqa: E402  (the soak's disk-full fault)


def _recording_runtime(field, tmp_path, cycles_before=60):
    from onboard.runtime.recorder import Recorder

    log = tmp_path / "run.log"
    rec = Recorder(str(log), {"type": "header", "t": 0.0, "version": 1, "field": "paper"}, flush_every=0.05)
    backend_rt = _runtime(field, __import__("hal.registry", fromlist=["open_backend"]).open_backend("sim://?seed=4",
                                                                                                  field=field))
    backend_rt.out.recorder = rec
    handed = [0]
    put = rec.put

    def counting(r, validated=False):
        handed[0] += 1
        return put(r, validated)

    rec.put = counting
    return backend_rt, rec, log, handed


def test_a_full_disk_suspends_the_recording_reports_it_once_and_loses_nothing_uncounted(field, tmp_path, capsys):
    import time

    from onboard.logs.log_format import LogReader
    from onboard.runtime import recorder as recorder_module

    rt, rec, log, handed = _recording_runtime(field, tmp_path)
    disk = DiskFull(rec.writer)
    recorder_module.RETRY_SECONDS, old = 0.2, recorder_module.RETRY_SECONDS
    try:
        rt.run(cycles=60)
        time.sleep(0.2)
        disk.full = True
        for _ in range(3):  # 3 x 30 cycles on a full disk, wall time passing for the writer
            rt.run(cycles=rt.cycles + 30)
            time.sleep(0.15)
        err = capsys.readouterr().err
        stats = rt.stats()
        assert stats["record_suspended"] == 1 and stats["record_errors"] == 1
        assert err.count("recording suspended: No space left on device") == 1  # once, not every cycle
        disk.full = False
        time.sleep(0.5)  # the writer retries and resumes
        rt.run(cycles=rt.cycles + 60)
        rt.close()
    finally:
        recorder_module.RETRY_SECONDS = old
    reader = LogReader(str(log))
    records = list(reader)
    assert reader.damage is None  # the log reads back whole: cut back to its last synced record
    gaps = [r for r in records if r["type"] == "gap"]
    trailer = records[-1]
    assert len(gaps) == 1 and gaps[0]["dropped"] > 0 and trailer["type"] == "recording"
    in_log = len(records) - len(gaps) - 1
    assert in_log + rec.dropped == handed[0]  # every record handed in is on disk or counted as dropped
    assert trailer["dropped"] == rec.dropped


def test_every_stop_path_on_a_full_disk_is_clean(field, tmp_path):
    rt, rec, log, handed = _recording_runtime(field, tmp_path)
    rt.run(cycles=30)
    disk = DiskFull(rec.writer)
    disk.full = True
    rt.run(cycles=60)
    reply = rt._command({"cmd": "record_stop"})  # the control channel's stop: no exception out of it
    assert reply["ok"] and rt.recorder is None
    rt.close()  # and the runtime's own: neither
    assert log.exists()


def test_run_writes_its_stats_on_a_full_disk(tmp_path, monkeypatch):
    import json

    from onboard.logs import log_format

    real = log_format.LogWriter.__init__

    def failing_after_header(self, path, exclusive=False):
        real(self, path, exclusive)
        calls = [0]

        def write(fd, data):
            import errno
            import os

            calls[0] += 1
            if calls[0] > 1:  # the header gets through, then the disk is full
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return os.write(fd, data)

        self._os_write = write

    monkeypatch.setattr(log_format.LogWriter, "__init__", failing_after_header)
    stats = tmp_path / "stats.json"
    assert main(["run", "--hal", "sim://?seed=1", "--fast", "--telemetry", "none", "--cycles", "200",
                 "--record", str(tmp_path / "r.log"), "--stats-json", str(stats), "--quiet"]) == 0
    st = json.loads(stats.read_text())
    assert st["record_errors"] >= 1 and st["recorded_on_disk"] == 0 and st["record_dropped"] > 0


# -- also measured: a backward clock jump and the landmark history --------------------

def test_a_backward_clock_jump_leaves_no_stale_history():
    from onboard.landmarks.config import FilterConfig
    from onboard.landmarks.landmark_history import LandmarkHistory

    h = LandmarkHistory(FilterConfig().landmark_history, 6)
    h.add(100.0, np.array([0, 1]), np.array([1.0, 2.0]), np.array([0.1, 0.2]), np.array([1.0, 1.0]))
    h.expire(101.0)
    assert len(h) == 2
    h.expire(70.0)  # the clock jumped back 31 s: those observations are not 31 s in the future
    assert len(h) == 0


def test_a_fast_run_is_the_same_run_however_loaded_the_machine():
    """--fast: the loop's time is its schedule's, not the machine's (a loaded CI box ran
    late cycles, skipped deadlines, and turned the head elsewhere)."""
    import time

    from onboard.runtime.launcher import build, parse_launch

    def run(slow):
        rt, _ = build(parse_launch(["--hal", "sim://?seed=3&scenario=figure-8", "--fast", "--telemetry", "none"]))
        poll = rt.backend.poll

        def loaded_poll():
            if slow and rt.cycles % 7 == 3:
                time.sleep(0.05)  # this cycle runs late: over its 33 ms period
            return poll()

        rt.backend.poll = loaded_poll
        rt.estimates = []
        rt.run(cycles=150)
        rt.close()
        return rt.estimates, rt.rate.overruns

    quick, _ = run(False)
    loaded, overruns = run(True)
    assert overruns > 10  # counted as they would be at the real rate ...
    assert loaded == quick  # ... and the run is the same
