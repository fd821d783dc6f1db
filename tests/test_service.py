"""The runtime as a service: sd_notify (READY, WATCHDOG at the configured rate,
STOPPING) against a fake $NOTIFY_SOCKET, a hung loop noticed and restarted, the
recordings' disk budget, and a full disk under a service's recording."""

import os
import signal
import socket
import sys
import time

from fake_systemd import FakeServiceManager
from onboard.logs.log_format import LogReader
from onboard.runtime.recordings import MB, RecordingsBudget
from onboard.runtime.service import ServiceNotifier


def _listener(tmp_path, name="notify.sock"):
    path = str(tmp_path / name)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(1.0)
    return path, s


# -- the notifier --------------------------------------------------------------------

def test_without_notify_socket_nothing_is_sent():
    n = ServiceNotifier({})
    assert not n.active
    n.send_ready("x")
    n.tick(0.0)
    n.send_stopping()
    assert n.sent == 0 and n.failed == 0


def test_ready_watchdog_and_stopping_reach_the_socket(tmp_path):
    path, s = _listener(tmp_path)
    n = ServiceNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"})
    assert n.active and n.watchdog_interval == 0.5
    n.send_ready("cycle 1")
    n.send_ready("again")  # once only
    for now in (0.0, 0.1, 0.49, 0.5, 0.7, 1.01):
        n.tick(now, lambda: "status")
    n.send_stopping()
    got = []
    while True:
        try:
            got.append(s.recv(4096).decode())
        except socket.timeout:
            break
    assert got[0] == "READY=1\nSTATUS=cycle 1"
    assert got[1:4] == ["WATCHDOG=1\nSTATUS=status"] * 3  # at 0.0, 0.5 and 1.01: every half of WATCHDOG_USEC
    assert got[4].startswith("STOPPING=1") and len(got) == 5


def test_the_abstract_namespace_and_a_foreign_watchdog_pid(tmp_path):
    name = f"legged-mcl-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(1.0)
    n = ServiceNotifier({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_interval is None  # the watchdog is someone else's
    n.send_ready()
    assert s.recv(100) == b"READY=1"


def test_a_dead_manager_is_counted_never_raised(tmp_path):
    n = ServiceNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody.sock"), "WATCHDOG_USEC": "100000"})
    n.send_ready()
    n.tick(0.0)
    assert n.failed == 2 and n.sent == 0


# -- the real runtime under a fake service manager --------------------------------------

def _service_cmd(tmp_path, extra=()):
    return [sys.executable, "-m", "onboard", "--hal", "sim://?seed=3", "--telemetry", "none", "--quiet", *extra]


def test_the_runtime_speaks_the_protocol_and_stops_cleanly_on_sigterm(tmp_path):
    robot = tmp_path / "robot.toml"
    robot.write_text("[runtime]\nrecord_runs = true\n")
    mgr = FakeServiceManager(tmp_path, watchdog_sec=1.0)
    try:
        mgr.start(_service_cmd(tmp_path, ["--config", str(robot)]), cwd=tmp_path, restart=False)
        assert mgr.wait_for(1, "READY", 30), mgr.process.stderr.read() if mgr.process.poll() is not None else ""
        time.sleep(3.0)
        mgr.process.send_signal(signal.SIGTERM)
        assert mgr.process.wait(timeout=20) == 0
        time.sleep(0.2)
    finally:
        mgr.stop()
    ready, pings, stopping = (mgr.of_start(1, k) for k in ("READY", "WATCHDOG", "STOPPING"))
    assert len(ready) == 1 and len(stopping) == 1
    after = [t for t in pings if t > ready[0]]
    gaps = [b - a for a, b in zip(after, after[1:])]
    assert len(after) >= 5 and max(gaps) < 0.75 and min(gaps) > 0.3, gaps  # every 0.5 s (half of WatchdogSec)
    assert stopping[0] > max(pings)
    assert all("STATUS" in f for _, _, f in mgr.messages)  # `systemctl status` shows the pose
    logs = list((tmp_path / "recordings").glob("run-*.log"))
    assert len(logs) == 1
    records = list(LogReader(str(logs[0])))
    assert records[-1]["type"] == "recording" and records[-1]["dropped"] == 0  # closed cleanly: the trailer


def test_a_hung_loop_stops_pinging_and_is_restarted(tmp_path):
    """SIGSTOP freezes the loop as a hang would: the pings stop, the manager's watchdog
    kills it, and the restarted service is READY again."""
    mgr = FakeServiceManager(tmp_path, watchdog_sec=1.0)
    try:
        mgr.start(_service_cmd(tmp_path), cwd=tmp_path)
        assert mgr.wait_for(1, "READY", 30)
        time.sleep(1.0)
        frozen = time.monotonic()
        os.kill(mgr.process.pid, signal.SIGSTOP)
        assert mgr.wait_for(2, "READY", 30), "not restarted"
        assert len(mgr.kills) == 1 and 0.4 <= mgr.kills[0] - frozen < 2.5  # the last ping came up to 0.5 s before
        assert not [t for t in mgr.of_start(1, "WATCHDOG") if t > frozen + 0.1]  # the hung loop sent nothing
        assert mgr.wait_for(2, "WATCHDOG", 5)
        mgr.process.send_signal(signal.SIGTERM)
        mgr.process.wait(timeout=20)
    finally:
        mgr.stop()
        if mgr.process.poll() is None:
            mgr.process.kill()


# -- the recordings' disk budget ---------------------------------------------------------

def _log(folder, name, mb, age):
    path = folder / name
    path.write_bytes(b"\0" * int(mb * MB))
    t = time.time() - age
    os.utime(path, (t, t))
    return path


def test_over_budget_the_oldest_finished_go_first_and_the_current_never(tmp_path):
    current = _log(tmp_path, "current.log", 1.0, age=500)  # the oldest of all, but being written
    old = [_log(tmp_path, f"run-{i}.log", 1.0, age=400 - 100 * i) for i in range(4)]  # run-0 oldest
    other = _log(tmp_path, "notes.txt", 5.0, age=900)  # not a recording
    os.symlink(old[3], tmp_path / "link.log")  # a link is never followed nor removed
    budget = RecordingsBudget(tmp_path, 3.0, current=lambda: [str(current)], start=False)
    budget.enforce()
    assert current.exists() and other.exists() and (tmp_path / "link.log").is_symlink()
    assert [p.exists() for p in old] == [False, False, True, True]  # 5 MB -> 3 MB: the two oldest finished
    c = budget.counters()
    assert c["recordings_removed"] == 2 and c["recordings_mb"] == 3.0 and c["recordings_files"] == 3
    assert c["recordings_over_budget"] == 0 and c["recordings_free_mb"] > 0
    events = budget.take_events()
    assert len(events) == 1 and "removed the 2 oldest" in events[0] and "run-0.log" in events[0]


def test_a_current_recording_alone_over_budget_is_kept_and_said_once(tmp_path):
    current = _log(tmp_path, "big.log", 2.0, age=10)
    budget = RecordingsBudget(tmp_path, 1.0, current=lambda: [str(current)], start=False)
    budget.enforce()
    budget.enforce()
    assert current.exists() and budget.over_budget
    events = budget.take_events()
    assert len(events) == 1 and "never removed" in events[0]


def test_no_budget_removes_nothing(tmp_path):
    for i in range(3):
        _log(tmp_path, f"r{i}.log", 1.0, age=i)
    budget = RecordingsBudget(tmp_path, 0, start=False)
    budget.enforce()
    assert len(list(tmp_path.glob("*.log"))) == 3 and budget.counters()["recordings_mb"] == 3.0


def _service_runtime(tmp_path, budget_mb):
    from onboard.runtime.launcher import build, parse_launch

    robot = tmp_path / "robot.toml"
    robot.write_text(f'[runtime]\nrecord_runs = true\nrecordings = "{tmp_path / "rec"}"\n'
                     f"recordings_budget_mb = {budget_mb}\n")
    runtime, _ = build(parse_launch(["--config", str(robot), "--hal", "sim://?seed=2", "--fast",
                                     "--telemetry", "tcp://127.0.0.1:*"]))
    return runtime


def test_a_service_keeps_its_recordings_within_budget_and_reports_it(tmp_path, capsys):
    (tmp_path / "rec").mkdir()
    for i in range(3):
        _log(tmp_path / "rec", f"run-old-{i}.log", 0.4, age=1000 - i)
    runtime = _service_runtime(tmp_path, budget_mb=1.0)
    runtime.out.budget.interval = 0.05
    try:
        runtime.run(cycles=90)
        time.sleep(0.3)
        runtime.run(cycles=100)
        stats = runtime.stats()
    finally:
        runtime.close()
    left = sorted(p.name for p in (tmp_path / "rec").glob("*.log"))
    assert "run-old-0.log" not in left and any(n.startswith("run-2") for n in left), left  # its own recording stays
    assert stats["recordings_removed"] >= 1 and stats["recordings_budget_mb"] == 1.0 and "recordings_mb" in stats
    assert "over the 1 MB budget: removed" in capsys.readouterr().err


def test_a_full_disk_stops_recording_with_a_message_and_localization_goes_on(tmp_path, capsys):
    import threading

    import msgpack
    import zmq

    from tools.commands.faults import DiskFull

    runtime = _service_runtime(tmp_path, budget_mb=100)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.connect(runtime.telemetry.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"error")
    sub.setsockopt(zmq.SUBSCRIBE, b"pose")
    got, done = {b"error": [], b"pose": []}, threading.Event()

    def read():
        while not done.is_set():
            if sub.poll(50):
                topic, payload = sub.recv_multipart()[:2]
                got[topic].append(msgpack.unpackb(payload))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        runtime.run(cycles=30)
        time.sleep(0.2)
        disk = DiskFull(runtime.recorder.writer)
        disk.full = True
        for _ in range(4):  # real time for the writer between runs; the loop itself never waits
            runtime.run(cycles=runtime.cycles + 30)
            time.sleep(0.1)
        time.sleep(0.2)
        stats = runtime.stats()
    finally:
        done.set()
        reader.join()
        sub.close(0)
        runtime.close()
    assert stats["record_suspended"] == 1 and stats["cycles"] == 150
    assert any("recording suspended: No space left on device" in e["error"] for e in got[b"error"]), got[b"error"]
    assert "recording suspended: No space left on device" in capsys.readouterr().err
    poses = got[b"pose"]
    assert len(poses) > 60 and poses[-1]["cycle"] > 120  # the pose goes on being published
