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

    timeline = log_timeline(str(poisoned_log))  # view's and plot's replay
    assert len(timeline.frames) == 90 and "2 bad record(s) skipped" in timeline.warning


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
    """The loop's telemetry work for `seconds` at 30 Hz: (the most CPU one serve() took in s,
    pose messages a subscriber got, poses published). CPU time, not wall time: a loaded machine
    (CI, a soak beside) stretches the wall clock, while a flood would cost this thread's CPU."""
    import time

    got, worst, sent, end = 0, 0.0, 0, time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.thread_time()
        tel.serve()
        worst = max(worst, time.thread_time() - t0)
        sent += tel.publish("pose", {"x": 1.0}, 0.0)
        while sub is not None and sub.poll(0):
            sub.recv_multipart()
            got += 1
        time.sleep(1 / 30)
    return worst, got, sent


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
    worst, got, sent = _serve_for(tel, 4, sub)
    attacker.wait()
    grown = resident_mb() - before
    c = tel.counters()
    sub.close(0)
    tel.close()
    assert grown < 8, f"the runtime grew {grown:.1f} MB under the flood"
    assert worst < 0.01, f"one serve() took {worst * 1e3:.1f} ms"
    assert c["telemetry_floods"] >= 1 and c["telemetry_banned"] == 1  # the attacker's address, not ours
    assert got >= 0.8 * sent  # the honest subscriber (another address) kept getting its poses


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
    worst, got, _ = _serve_for(tel, 2.0, late)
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
    attacker = launch(attack, f"tcp://127.0.0.1:{port}", 6)  # 3 s of bad messages, then 3 s of good frames
    bound = time.monotonic() + 10  # a loaded machine starts the attacker late: the camera would back off
    while time.monotonic() < bound:  # past its bad phase before ever meeting it
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.05)
    cam = ZmqCameraBackend(f"tcp://127.0.0.1:{port}", silence=1.0)
    before = resident_mb()
    frames, peak = 0, 0.0
    end = time.monotonic() + 6.5
    while time.monotonic() < end:
        frames += len(cam.poll())  # never blocks, whatever arrives (counted, not kept: 100 kB each)
        peak = max(peak, resident_mb() - before)
        time.sleep(1 / 30)
    attacker.wait()
    st = cam.status()
    cam.close()
    # before: libzmq buffered each 200 MB multipart message whole (RSS +200 MB); a 2.8 MB part dropped the camera
    assert peak < 10, f"{peak:.0f} MB more during the {attack} attack"
    assert frames > 10, f"the camera did not come back: {st}"
    assert st["camera_multipart" if attack == "camera-multipart" else "camera_oversize"] >= 1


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


# -- 7 and 9. paths named by input; the viewer --------------------------------------------

@pytest.mark.parametrize("target", ["/dev/zero", "fifo"])
def test_a_log_header_naming_a_device_or_a_fifo_is_refused_quickly(tmp_path, target, capsys):
    import os
    import time

    if target == "fifo":
        target = str(tmp_path / "map.yaml")
        os.mkfifo(target)
    log = tmp_path / "laser.log"
    with LogWriter(log) as w:
        w.write({"type": "header", "t": 0.0, "version": 1, "map": target})
    t0 = time.monotonic()
    assert main(["replay", str(log)]) == 2
    assert time.monotonic() - t0 < 5
    err = capsys.readouterr().err
    assert "not a regular file" in err and "Traceback" not in err


def test_a_config_naming_a_fifo_is_refused(tmp_path, capsys):
    import os

    fifo = tmp_path / "robot.toml"
    os.mkfifo(fifo)
    assert main(["run", "--config", str(fifo), "--cycles", "1"]) == 2
    assert "not a regular file" in capsys.readouterr().err


def _live_viewer(messages):
    """A LiveSource fed `messages` (topic, payload) by a local publisher; its state after."""
    import time

    import zmq

    from onboard.runtime.telemetry import Telemetry
    from tools.viewer.view_cmd import LiveSource

    tel = Telemetry("tcp://127.0.0.1:*")
    src = LiveSource(tel.endpoint)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        tel.serve()
        time.sleep(0.02)
    for topic, payload in messages:
        tel.publish(topic, payload, 1.0)
    tel.publish("pose", {"x": 1.0, "y": 0.0, "theta": 0.0, "confidence": 1.0}, 1.0)
    end = time.monotonic() + 1.0
    while time.monotonic() < end and src.seq == 0:
        time.sleep(0.02)
    alive = src.thread.is_alive()
    meta = src.meta()
    src.close()
    tel.close()
    del zmq
    return alive, src, meta


@pytest.mark.parametrize("static", [{"map": 5}, {"map": "/dev/zero"}, {"map": ["x"]}, {"field": "nope"}])
def test_a_hostile_static_message_opens_nothing_and_stops_nothing(static):
    alive, src, meta = _live_viewer([("static", static)])
    assert alive and src.seq == 1 and src.world is None  # the pose after it still arrived
    if static.get("map") == "/dev/zero":
        assert "not opened from the network" in meta["warning"]


def _get(url, path, host=None):
    import http.client
    from urllib.parse import urlsplit

    u = urlsplit(url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=5)
    c.putrequest("GET", path, skip_host=True)
    c.putheader("Host", host or u.netloc)
    c.endheaders()
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, body


def test_the_viewer_checks_the_host_header_paths_and_idle_connections(tmp_path, monkeypatch):
    import socket
    import time

    from tools.viewer import view_cmd
    from tools.viewer.view_cmd import LogSource, serve

    monkeypatch.setattr(view_cmd.Handler, "timeout", 1.0)  # (10 s on the robot's laptop)
    log = tmp_path / "v.log"
    assert main(["sim", "--seconds", "1", "--record", str(log)]) == 0
    server, url = serve(LogSource(str(log)), port=0)
    try:
        assert _get(url, "/api/meta")[0] == 200
        assert _get(url, "/api/meta", host=f"localhost:{server.server_address[1]}")[0] == 200
        assert _get(url, "/api/meta", host="evil.example:80")[0] == 403  # DNS rebinding
        assert _get(url, "/%00")[0] == 400 and _get(url, "/a\x00b".replace("\x00", "%00"))[0] == 400
        idle = socket.create_connection(server.server_address)
        idle.settimeout(15)
        t0 = time.monotonic()
        assert idle.recv(1) == b""  # the server hung up on a connection that said nothing
        assert time.monotonic() - t0 < 5
        idle.close()
    finally:
        server.shutdown()


def test_a_silent_sensor_is_reported_once_and_its_return_too(field, capsys):
    backend = ListBackend([[{"type": "landmarks", "t": 0.1, "observations": []}]])
    rt = _runtime(field, backend)
    rt.run(cycles=100)  # 3.3 s with no camera frame after the first
    err = capsys.readouterr().err
    assert err.count("no camera frame or scan for") == 1
    st = rt.stats()
    assert st["sensor_silent"] == 1 and st["sensor_silent_s"] > 2.0 and st["sensor_silences"] == 1
    backend.polls.append([{"type": "landmarks", "t": 4.0, "observations": []}])
    backend.k = len(backend.polls) - 1
    rt.run(cycles=rt.cycles + 2)
    assert "the sensor is back" in capsys.readouterr().err and rt.stats()["sensor_silent"] == 0


# -- 6. a flood of valid serial frames --------------------------------------------------

def test_a_flood_of_valid_serial_frames_neither_stalls_the_poll_nor_floods_the_filter(field):
    import os

    from hal.devices import serial_protocol as sp
    from hal.devices.serial_backend import FLOOD, POLL_BYTES, READ_CHUNK, SerialBackend

    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    backend = SerialBackend(os.ttyname(slave), baud=1_000_000)
    os.set_blocking(master, False)
    frames = b"".join(sp.encode_frame(sp.OBSERVATIONS, k & 0xFF, {"t": 1.0 + k * 1e-3, "observations": [
        {"landmark": "goal-blue", "bearing": 0.1, "distance": 2.0}]}) +
        sp.encode_frame(sp.ODOMETRY, k & 0xFF, {"t": 1.0 + k * 1e-3, "dx": 0.001, "dy": 0.0, "dtheta": 0.0})
        for k in range(2000))
    written, worst, got, most, composed = 0, 0, [], 0, []
    port_read, taken = backend.port.read, []

    def counted_read(n):  # the bytes each poll takes from the port: counted, not timed (any host, any load)
        chunk = port_read(n)
        taken.append(len(chunk))
        return chunk

    backend.port.read = counted_read
    for _ in range(100):  # the controller keeps the port full for 100 polls
        try:
            written += os.write(master, frames[written % len(frames):][:16384])
        except BlockingIOError:
            pass
        superseded = backend.superseded
        taken.clear()
        polled = backend.poll()
        worst = max(worst, sum(taken))
        got += polled
        most = max([most] + [sum(r["type"] == kind for r in polled) for kind in ("odometry", "landmarks")])
        # FLOOD + 1 set aside: more than FLOOD + 1 of one kind came, and frames alternate between the two
        # kinds, so odometry flooded too and went on composed, as one record
        if backend.superseded - superseded >= FLOOD + 1:
            composed += [r for r in polled if r["type"] == "odometry"]
    backend.close()
    os.close(master)
    os.close(slave)
    assert 0 < worst <= POLL_BYTES + READ_CHUNK, f"a poll read {worst} bytes"  # bounded, however full the port
    # a poll passes on at most FLOOD records of a kind (beyond: the newest observations, one composed
    # odometry); on a loaded machine a poll can read only a few frames, which pass as they are
    assert most <= FLOOD and len(got) / 100 <= 2 * FLOOD
    assert backend.superseded > 100
    assert len(composed) > 20 and all(r["dx"] > 0.001 for r in composed)  # several 1 mm steps in each


def test_a_controller_that_stops_reading_never_blocks_the_loop(monkeypatch):
    """A controller that hangs (or a hostile one) and stops reading fills the port's output
    buffer: the commands that do not fit are dropped and counted, the call returns at once
    (pyserial's write with write_timeout=0 retried EAGAIN forever), and when it reads again
    the cut frame is dropped alone and the next command arrives whole."""
    import os
    import threading
    import tty

    from hal.devices import serial_backend
    from hal.devices import serial_protocol as sp
    from hal.devices.serial_backend import SerialBackend

    writes = {"whole": 0, "part": 0}

    class CountedWrites:  # the backend's os, its writes counted: whole, in part (none: EAGAIN)
        def __getattr__(self, name):
            return getattr(os, name)

        def write(self, fd, data):
            n = os.write(fd, data)
            writes["whole" if n == len(data) else "part"] += 1
            return n

    monkeypatch.setattr(serial_backend, "os", CountedWrites())
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    backend = SerialBackend(os.ttyname(slave), baud=1_000_000)

    def commands():
        for k in range(20000):  # ~0.7 MB of commands, far beyond a pty's buffer
            backend.walk(0.1, 0.0, k * 1e-4)

    sender = threading.Thread(target=commands, daemon=True)
    sender.start()
    sender.join(30)
    blocked = sender.is_alive()
    if blocked:  # end the test: read so the spinning write gets through
        while sender.is_alive():
            try:
                os.read(master, 65536)
            except BlockingIOError:
                pass
    assert not blocked, "a command write waited on a controller that does not read"
    assert backend.dropped_commands > 1000
    reader, got = sp.FrameReader(), []
    for _ in range(2):  # what the buffer held, then one command after the controller reads again
        while True:
            try:
                got += reader.feed(os.read(master, 65536))
            except BlockingIOError:
                break
        backend.walk(0.25, 0.0, 0.5)
    backend.close()
    os.close(master)
    os.close(slave)
    # every command written whole arrives (the pty takes its buffer in bursts: several may be cut),
    # and only the ones cut short are bad, never the command after one
    assert len(got) > 100 and len(got) == writes["whole"] - 1  # the last walk is not read
    assert reader.counters.errors() <= writes["part"]
    assert got[-1][0] == sp.WALK_COMMAND and got[-1][2] == {"vx": 0.25, "vy": 0.0, "vtheta": 0.5}


def test_merged_odometry_ends_where_the_steps_do():
    from hal.devices.serial_backend import merged_odometry
    from onboard.filter.motion_model import compose

    steps = [{"type": "odometry", "t": k, "dx": 0.01, "dy": -0.003, "dtheta": 0.07} for k in range(9)]
    x = y = th = 0.0
    for r in steps:
        x, y, th = compose(x, y, th, r["dx"], r["dy"], r["dtheta"])
    m = merged_odometry(steps)
    assert compose(0.0, 0.0, 0.0, m["dx"], m["dy"], m["dtheta"]) == pytest.approx((x, y, th), abs=1e-12)
    assert m["t"] == 8 and all(type(m[k]) is float for k in ("dx", "dy", "dtheta"))


# -- 8. the control channel's keys and recordings ----------------------------------------

@pytest.fixture
def key_dir(tmp_path):
    d = tmp_path / "keys"
    for name in ("robot", "laptop"):
        assert main(["keys", "--out", str(d), "--name", name]) == 0
    clients = d / "clients"
    clients.mkdir()
    (clients / "laptop.key").write_bytes((d / "laptop.key").read_bytes())
    return d


def test_keys_are_created_private_from_the_start(key_dir, monkeypatch):
    import os
    import stat

    assert stat.S_IMODE(os.stat(key_dir / "robot.key_secret").st_mode) == 0o600
    assert stat.S_IMODE(os.stat(key_dir / "robot.key").st_mode) == 0o644
    seen = []  # every os.open the key writer makes: the secret never exists with a wider mode
    real_open = os.open

    def spy(path, flags, mode=0o777, **kw):
        seen.append((str(path), mode))
        return real_open(path, flags, mode, **kw)

    monkeypatch.setattr(os, "open", spy)
    assert main(["keys", "--out", str(key_dir), "--name", "other"]) == 0
    assert (str(key_dir / "other.key_secret"), 0o600) in seen


def test_a_secret_key_others_can_read_is_refused(key_dir):
    from onboard.errors import ConfigError
    from onboard.runtime.keys import load_server_keys

    (key_dir / "robot.key_secret").chmod(0o644)
    with pytest.raises(ConfigError, match="accessible by others.*chmod 600"):
        load_server_keys(key_dir / "robot.key_secret")


def test_a_broken_client_key_is_a_startup_error_naming_it(key_dir):
    from onboard.errors import ConfigError
    from onboard.runtime.control import ControlServer

    (key_dir / "clients" / "broken.key").write_text("not a key\n")
    with pytest.raises(ConfigError, match="broken.key: not a CURVE key file"):
        ControlServer("tcp://127.0.0.1:*", key_dir / "robot.key_secret", key_dir / "clients")


def test_a_client_directory_named_star_is_a_directory_not_any_key(key_dir, tmp_path, monkeypatch):
    """pyzmq's configure_curve reads location "*" as "allow any client"."""
    from onboard.runtime.control import ControlServer, request

    star = tmp_path / "*"
    star.mkdir()
    (star / "laptop.key").write_bytes((key_dir / "laptop.key").read_bytes())
    main(["keys", "--out", str(tmp_path / "k2"), "--name", "stranger"])
    monkeypatch.chdir(tmp_path)
    server = ControlServer("tcp://127.0.0.1:*", key_dir / "robot.key_secret", "*")
    try:
        import threading

        stop = threading.Event()

        def serve():
            while not stop.is_set():
                server.serve(lambda req: {"ok": True})
                stop.wait(0.01)

        threading.Thread(target=serve, daemon=True).start()
        assert request(server.endpoint, {"cmd": "status"}, key_dir / "robot.key", key_dir / "laptop.key_secret",
                       timeout=3) == {"ok": True}
        assert request(server.endpoint, {"cmd": "status"}, key_dir / "robot.key",
                       tmp_path / "k2" / "stranger.key_secret", timeout=1) is None
        stop.set()
    finally:
        server.close()


def test_static_telemetry_does_not_say_where_the_keys_are(key_dir, tmp_path):
    from onboard.runtime.launcher import build, parse_launch

    cfg = tmp_path / "robot.toml"
    cfg.write_text(f'[runtime]\ncontrol = "tcp://127.0.0.1:*"\ncontrol_secret_key = "{key_dir / "robot.key_secret"}"\n'
                   f'control_clients = "{key_dir / "clients"}"\n')
    rt, _ = build(parse_launch(["--config", str(cfg), "--hal", "sim://?seed=1", "--telemetry", "none"]))
    try:
        text = repr(rt.out.static)
        assert str(key_dir) not in text and rt.out.static["robot"]["runtime"]["control_secret_key"] is True
    finally:
        rt.close()


@pytest.mark.parametrize("name", ["../escape", "/etc/passwd", ".hidden", "a/b", "", "x" * 300, 5, None])
def test_record_start_takes_only_a_plain_name(field, tmp_path, name):
    rt = _runtime(field, ListBackend([]))
    rt.cfg = __import__("dataclasses").replace(rt.cfg, recordings=str(tmp_path / "rec"))
    with pytest.raises(ValueError, match="plain file name"):
        rt._command({"cmd": "record_start", "name": name})
    assert rt.recorder is None


def test_record_start_never_replaces_a_file_nor_blocks_on_a_fifo(field, tmp_path):
    import os
    import time

    rt = _runtime(field, ListBackend([]))
    rec_dir = tmp_path / "rec"
    rec_dir.mkdir()
    rt.cfg = __import__("dataclasses").replace(rt.cfg, recordings=str(rec_dir))
    (rec_dir / "keep.log").write_text("a user's log")
    os.mkfifo(rec_dir / "pipe.log")
    for name in ("keep", "pipe.log"):
        t0 = time.monotonic()
        with pytest.raises(ValueError, match="exists"):
            rt._command({"cmd": "record_start", "name": name})
        assert time.monotonic() - t0 < 0.5
    assert (rec_dir / "keep.log").read_text() == "a user's log"
    assert rt._command({"cmd": "record_start", "name": "new"})["ok"]
    rt.run(cycles=5)
    stop = rt._command({"cmd": "record_stop"})
    rt.close()
    assert stop["ok"] and stop["error"] is None and (rec_dir / "new.log").stat().st_size > 0


# -- telemetry with CURVE ------------------------------------------------------------------

def test_curve_telemetry_admits_listed_clients_only(key_dir, tmp_path):
    import time

    import zmq

    from onboard.runtime.keys import load_client_keys, load_server_keys, public_key
    from onboard.runtime.telemetry import Telemetry

    tel = Telemetry("tcp://127.0.0.1:*", curve=(*load_server_keys(key_dir / "robot.key_secret"),
                                                load_client_keys(key_dir / "clients")))
    main(["keys", "--out", str(tmp_path / "k2"), "--name", "stranger"])
    subs = {}
    for who, secret in (("laptop", key_dir / "laptop.key_secret"), ("stranger", tmp_path / "k2" / "stranger.key_secret"),
                        ("plain", None)):
        s = zmq.Context.instance().socket(zmq.SUB)
        s.setsockopt(zmq.LINGER, 0)
        if secret is not None:
            pub, sec = load_server_keys(secret)
            s.curve_serverkey, s.curve_publickey, s.curve_secretkey = public_key(key_dir / "robot.key"), pub, sec
        s.connect(tel.endpoint)
        s.setsockopt(zmq.SUBSCRIBE, b"pose")
        subs[who] = s
    got = dict.fromkeys(subs, 0)
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        tel.serve()
        tel.publish("pose", {"x": 1.0}, 0.0)
        for who, s in subs.items():
            while s.poll(0):
                s.recv_multipart()
                got[who] += 1
        time.sleep(0.02)
    for s in subs.values():
        s.close(0)
    tel.close()
    assert got["laptop"] > 20 and got["stranger"] == 0 and got["plain"] == 0


# -- commands that lost a user's data -------------------------------------------------------

def test_a_failed_replay_keeps_an_existing_output(tmp_path, capsys):
    keep = tmp_path / "keep.jsonl"
    keep.write_text("line\n" * 900)
    assert main(["replay", str(tmp_path / "nope.log"), "--out", str(keep)]) == 2
    assert keep.read_text() == "line\n" * 900
    assert "estimates before it were written" not in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["keep.jsonl"]  # no temporary left behind


def test_sim_record_never_overwrites_without_force(tmp_path, capsys):
    log = tmp_path / "mine.log"
    log.write_bytes(b"a user's log")
    assert main(["sim", "--seconds", "1", "--record", str(log)]) == 2
    assert "exists; give --force" in capsys.readouterr().err and log.read_bytes() == b"a user's log"
    assert main(["sim", "--seconds", "1", "--record", str(log), "--force"]) == 0
    assert list(read_log(log))[0]["type"] == "header"
    assert main(["run", "--hal", "sim://?seed=1", "--fast", "--telemetry", "none", "--cycles", "3",
                 "--record", str(log)]) == 2  # the runtime's --record too
    assert "exists; give --force" in capsys.readouterr().err


@pytest.mark.parametrize("seconds", ["0", "-5", "nan"])
def test_demo_refuses_a_duration_that_is_not_one(seconds, capsys):
    assert main(["demo", "--seconds", seconds]) == 2
    assert "--seconds must be a number > 0" in capsys.readouterr().err


def test_soak_says_what_all_leaves_out_and_reports_progress(monkeypatch, capsys):
    from tools.commands import soak

    monkeypatch.setattr(soak, "PROGRESS_SECONDS", 0.0)  # a line after every cycle: deterministic
    assert main(["soak", "--minutes", "0.1", "--fast", "--faults", "all"]) == 0
    err = capsys.readouterr().err
    assert "leaves out the serial-link faults (bit-flip, byte-drop, link-loss, serial-flood)" in err
    assert err.count("soak: ") >= 3  # the start line and progress lines


def test_a_curve_camera_takes_frames_from_its_publisher_only(key_dir, tmp_path):
    import time

    import zmq

    from hal.registry import open_backend
    from onboard.runtime.keys import load_server_keys
    from tools.commands.attacks import good_frame

    main(["keys", "--out", str(tmp_path / "k"), "--name", "camera"])
    (tmp_path / "k" / "camera.key_secret").chmod(0o600)
    def url(port):
        return f"zmq://127.0.0.1:{port}?server_key={tmp_path / 'k' / 'camera.key'}&key={key_dir / 'robot.key_secret'}"

    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.curve_publickey, pub.curve_secretkey = load_server_keys(tmp_path / "k" / "camera.key_secret")
    pub.curve_server = True
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    cam = open_backend(url(port))
    got, end = [], time.monotonic() + 2.0
    while time.monotonic() < end and len(got) < 3:
        pub.send_multipart(good_frame(time.monotonic()))
        got += cam.poll()
        time.sleep(0.05)
    cam.close()
    pub.close(0)
    assert len(got) >= 3  # frames from the publisher whose key it was given
    stranger = zmq.Context.instance().socket(zmq.PUB)  # a publisher without the key: never connects
    stranger.setsockopt(zmq.LINGER, 0)
    cam = open_backend(url(stranger.bind_to_random_port("tcp://127.0.0.1")))
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        stranger.send_multipart(good_frame(0.0))
        got_now = cam.poll()
        assert got_now == []
        time.sleep(0.05)
    cam.close()
    stranger.close(0)


def test_a_subscriber_leaving_is_no_error():
    """libzmq hands the XPUB an unsubscription, without a sender, for a peer that left."""
    from onboard.runtime.telemetry import Telemetry

    tel = Telemetry("tcp://127.0.0.1:*")
    sub = _subscriber(tel)
    _serve_for(tel, 0.5)
    sub.close(0)
    _serve_for(tel, 0.5)  # raised ZMQError (Invalid argument) reading the leaver's address
    c = tel.counters()
    tel.close()
    assert c["telemetry_connections"] == 0 and c["telemetry_floods"] == 0
