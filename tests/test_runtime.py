"""The on-board loop: pacing, overruns, robustness, recording and hardware-in-loop replay."""

import os
import signal
import threading
import time

import numpy as np
import pytest
from conftest import driver_of, FakeClock

from hal.base import Backend
from hal.registry import open_backend
from onboard.landmarks.config import FilterConfig
from onboard.runtime.config import RuntimeConfig
from onboard.landmarks.distance_correction import IDENTITY
from onboard.behaviour.behaviour import BehaviourConfig
from onboard.errors import HalError
from onboard.runtime.fixed_rate import FixedRate
from onboard.runtime.launcher import build, parse_launch
from onboard.landmarks.localizer import Localizer
from onboard.logs.log_format import read_log
from onboard.runtime.recorder import Recorder
from onboard.runtime.loop import STAGES, Outputs, Runtime



def test_fixed_rate_does_not_drift_over_10000_cycles():
    clock = FakeClock()
    rate = FixedRate(30.0, clock, clock.sleep)
    for k in range(10_000):
        clock.t += 0.004 + 0.02 * ((k * 7919) % 10) / 10  # uneven work, always shorter than a period
        rate.wait()
    assert clock.t - 1000.0 == pytest.approx(10_000 / 30.0, abs=1e-9)
    assert rate.overruns == 0 and rate.late_cycles == 0


def test_overruns_are_skipped_not_burst():
    clock = FakeClock()
    rate = FixedRate(10.0, clock, clock.sleep)
    clock.t += 0.05
    rate.wait()  # on time: deadline 1
    clock.t += 0.35  # a cycle 3.5 periods long: deadlines 2, 3 and 4 have passed
    rate.wait()
    assert rate.overruns == 3 and rate.late_cycles == 1
    assert rate.k == 5 and clock.t == pytest.approx(1000.5)  # the first deadline still ahead
    clock.t += 0.01
    rate.wait()  # back on the grid: one period later, not a burst of catch-up cycles
    assert clock.t == pytest.approx(1000.6) and rate.overruns == 3


def _runtime(field, backend, clock=None, recorder=None, telemetry=None, seed=3, task="figure-8", cfg=FilterConfig(),
             calibration=IDENTITY):
    clock = clock or FakeClock()
    rt = RuntimeConfig(task=task, telemetry="")
    return Runtime(backend, driver_of(Localizer(field, cfg, calibration, seed=seed)), rt, BehaviourConfig(),
                   Outputs(telemetry=telemetry, recorder=recorder), clock=clock, sleep=clock.sleep)


def test_sim_backend_is_driven_by_the_loop(field, calibration):
    backend = open_backend("sim://?seed=5&x=-1&y=0.5&theta=0.3", field=field)
    runtime = _runtime(field, backend, task="figure-8", calibration=calibration)
    stats = runtime.run(cycles=450)  # 15 s to localize from a uniform prior
    errors = []
    for _ in range(150):  # then 5 s walking the figure-8 by the estimate
        runtime.run(cycles=runtime.cycles + 1)
        tx, ty, _ = runtime.truth
        errors.append(((runtime.estimate.x - tx) ** 2 + (runtime.estimate.y - ty) ** 2) ** 0.5)
    stats = runtime.stats()
    assert stats["cycles"] == 600 and stats["frames"] == 600 and stats["bad_records"] == 0
    assert stats["overruns"] == 0  # the fake clock never runs late
    x, y, _ = backend.sim.pose
    assert (x, y) != pytest.approx((-1.0, 0.5), abs=0.3)  # the loop's walk commands moved it
    assert sum(errors) / len(errors) < 0.25
    for stage in ("hal", "filter", "behaviour", "telemetry", "recording", "total"):
        assert stats[f"{stage}_ms_median"] >= 0 and stats[f"{stage}_ms_max"] >= stats[f"{stage}_ms_median"]
    assert stats["peak_memory_mb"] > 0


class GarbageBackend(Backend):
    """Sends what a broken driver might: wrong types, NaNs, missing fields, and exceptions."""

    def __init__(self):
        self.k = 0

    def poll(self):
        self.k += 1
        if self.k % 5 == 0:
            raise OSError("device hiccup")
        t = self.k / 30.0
        return [
            {"type": "odometry", "t": t, "dx": float("nan"), "dy": 0.0, "dtheta": 0.0},
            {"type": "odometry", "t": t, "dx": "fast"},
            {"type": "landmarks", "t": t, "observations": "none"},
            {"type": "landmarks", "t": t, "observations": [{"landmark": "goal-yellow", "bearing": "left"}]},
            {"type": "landmarks", "t": t, "observations": [{"landmark": "nope", "bearing": 1.0}]},
            {"type": "odometry"},
            "not a record",
            {"type": "odometry", "t": t, "dx": 0.01, "dy": 0.0, "dtheta": 0.0},
        ]


def test_bad_sensor_data_is_counted_never_fatal(field):
    runtime = _runtime(field, GarbageBackend(), task="scan")
    stats = runtime.run(cycles=50)
    assert stats["cycles"] == 50
    assert stats["hal_errors"] == 10  # every fifth poll raised
    assert stats["bad_records"] == 40 * 6  # 40 good polls x 6 records that fail validation at the boundary
    assert stats["rejected_observations"] == 40  # a valid record naming a landmark this field does not have
    assert stats["internal_errors"] == 0
    assert all(map(lambda v: v == v, (runtime.estimate.x, runtime.estimate.y)))  # no NaN got in


class TrustedGarbage(GarbageBackend):
    """The same garbage, from a backend that says (wrongly) it checked its records."""

    validated = True


def test_the_driver_checks_again_only_what_its_source_did_not(field, tmp_path):
    from hal.combined import CombinedBackend
    from hal.replay_backend import ReplayBackend

    # a source that checks nothing: every bad record is caught by the driver (the test above);
    # one that says it checked: the driver trusts it, so what is fed is what was checked
    trusted = _runtime(field, TrustedGarbage(), task="scan")
    trusted.driver.feed_safely = lambda rec, validated=False: seen.append(validated)
    seen = []
    trusted.run(cycles=10)
    assert seen and all(seen)
    assert not _runtime(field, GarbageBackend(), task="scan").backend.validated
    log = tmp_path / "a.log"
    live, _ = build(parse_launch(["--hal", "sim://?seed=2", "--telemetry", "none", "--record", str(log)]))
    live.run(cycles=5)
    live.close()
    replay = ReplayBackend(str(log))
    assert replay.validated  # the log's reader checked every record it delivers
    assert not CombinedBackend(replay, GarbageBackend()).validated
    assert CombinedBackend(replay, ReplayBackend(str(log))).validated


def test_record_then_replay_gives_identical_estimates(field, tmp_path):
    log = tmp_path / "run.log"
    live, _ = build(parse_launch(["--hal", "sim://?seed=11&scenario=figure-8&disturbance=kidnap&every=5",
                                     "--telemetry", "none", "--record", str(log), "--seed", "4"]))
    assert live.cfg.task == "figure-8"  # from the URL's scenario
    live.clock = live.sleep = None  # pace with a fake clock: this test is about content, not time
    clock = FakeClock()
    live.clock, live.sleep = clock, clock.sleep
    live.estimates = []
    live.run(cycles=400)
    live.backend.close()
    live.recorder.close(t=live.sensor_t)
    assert live.recorder.dropped == 0

    replay, _ = build(parse_launch(["--hal", f"replay://{log}", "--telemetry", "none"]))
    clock = FakeClock()
    replay.clock, replay.sleep = clock, clock.sleep
    replay.estimates = []
    replay.run()
    assert replay.backend.finished and replay.backend.warning is None
    assert len(replay.estimates) == len(live.estimates) == 400
    assert replay.estimates == live.estimates  # bit for bit: same inputs, same seed, same config


def test_truncated_log_replays_up_to_the_cut(field, tmp_path):
    log = tmp_path / "run.log"
    backend = open_backend("sim://?seed=2", field=field)
    rec = Recorder(log, backend.header)
    for _ in range(100):
        for r in backend.poll():
            rec.put(r)
    rec.close(t=backend.sim.t)
    data = log.read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(data[: len(data) * 2 // 3])
    complete = sum(1 for r in read_log(log) if r["type"] == "landmarks")
    replay = _runtime(field, open_backend(f"replay://{cut}"), task="scan")
    replay.run()
    assert replay.backend.finished
    assert "truncated" in replay.backend.warning and "\n" not in replay.backend.warning
    assert 0.5 * complete < replay.driver.frames < complete


def test_recorder_drops_rather_than_blocks(tmp_path):
    rec = Recorder(tmp_path / "r.log", {"type": "header", "t": 0.0, "version": 1, "field": "paper"}, max_queue=4)
    disk = threading.Event()  # a stalled disk: the writer thread blocks on its first write
    write = rec.writer.write
    rec.writer.write = lambda r: (disk.wait(), write(r))
    results = [rec.put({"type": "odometry", "t": 0.1 * i, "dx": 0.0, "dy": 0.0, "dtheta": 0.0}) for i in range(10)]
    disk.set()
    assert rec.dropped == sum(not r for r in results) >= 5  # at most 4 queued + 1 being written
    rec.close(t=1.0)
    recs = list(read_log(tmp_path / "r.log"))
    assert recs[-1]["type"] == "recording" and recs[-1]["dropped"] == rec.dropped
    assert len(recs) == 1 + (10 - rec.dropped) + 1


def test_a_stalled_disk_holds_at_most_the_byte_bound_of_frames(tmp_path):
    """Camera frames waiting for the writer are bounded in bytes too (4096 records of 100 kB
    frames would be 400 MB): past the bound frames are dropped and counted, small records
    still go in, and once the writer catches up frames are taken again."""
    frame = {"type": "frame", "t": 0.0, "width": 208, "height": 160, "format": "ycbcr", "data": bytes(208 * 160 * 3)}
    rec = Recorder(tmp_path / "r.log", {"type": "header", "t": 0.0, "version": 1, "field": "paper"},
                   max_queued_bytes=3 * len(frame["data"]))
    disk = threading.Event()
    write = rec.writer.write
    rec.writer.write = lambda r: (disk.wait(), write(r))
    frames = [rec.put(dict(frame, t=0.1 * i)) for i in range(10)]
    small = rec.put({"type": "odometry", "t": 1.0, "dx": 0.0, "dy": 0.0, "dtheta": 0.0})
    assert 3 <= sum(frames) <= 4 and small  # 3 queued (+1 the writer may have taken) and the odometry
    disk.set()
    deadline = time.monotonic() + 5
    while rec._q.qsize() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rec.put(dict(frame, t=2.0))  # caught up: frames go in again
    rec.close(t=2.0)
    assert rec.dropped == 10 - sum(frames)


def test_sigterm_stops_the_loop_and_flushes_the_recording(field, tmp_path):
    log = tmp_path / "run.log"
    runtime, _ = build(parse_launch(["--hal", "sim://?seed=1", "--telemetry", "none", "--record", str(log)]))
    clock = FakeClock()
    runtime.clock, runtime.sleep = clock, clock.sleep
    previous = runtime.install_signal_handlers()
    try:
        calls = {"n": 0}

        def poll_then_signal(poll=runtime.backend.poll):
            calls["n"] += 1
            if calls["n"] == 50:
                os.kill(os.getpid(), signal.SIGTERM)
            return poll()

        runtime.backend.poll = poll_then_signal
        runtime.run()
    finally:
        runtime.restore_signal_handlers(previous)
    assert 50 <= runtime.cycles <= 51
    runtime.recorder.close(t=runtime.sensor_t)
    recs = list(read_log(log))
    assert recs[-1]["type"] == "recording"
    assert sum(r["type"] == "landmarks" for r in recs) == runtime.driver.frames


def test_the_run_command_gives_back_the_signal_handlers_it_took():
    """A finished `run` leaves no handler bound to its runtime: processes forked later
    (the experiment's pool) inherit the handlers, and SIGTERM must still end them."""
    from tools.cli import main

    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert main(["run", "--hal", "sim://?seed=1", "--telemetry", "none", "--cycles", "3", "--fast", "--quiet"]) == 0
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_a_looped_replay_plays_the_log_again_with_the_clock_running_on(field, tmp_path):
    """replay://log?loop=3: the same records three times over, each pass's times after the last's."""
    log = tmp_path / "run.log"
    live, _ = build(parse_launch(["--hal", "sim://?seed=2&scenario=figure-8", "--telemetry", "none", "--record",
                                  str(log), "--fast", "--cycles", "40"]))
    live.run(cycles=40)
    live.backend.close()
    live.recorder.close(t=live.sensor_t)
    once = [r for r in read_log(log)][1:]
    backend = open_backend(f"replay://{log}?loop=3", field=field)
    got = []
    while not backend.finished:
        got += backend.poll()
    assert len(got) == 3 * len(once) and backend.status()["replay_pass"] == 3
    span = once[-1]["t"] - once[0]["t"]
    sensors = sum(r["type"] == "landmarks" for r in once)
    for k in range(3):
        part = got[k * len(once):(k + 1) * len(once)]
        assert [dict(r, t=0) for r in part] == [dict(r, t=0) for r in once]  # the same records
        shift = k * (span + span / (sensors - 1))  # a frame's interval between passes
        assert all(abs(r["t"] - (o["t"] + shift)) < 1e-9 for r, o in zip(part, once))
    times = [r["t"] for r in got]
    assert times == sorted(times)


def test_a_recording_of_a_replay_has_one_trailer_of_its_own(tmp_path):
    """A replayed recording's trailers (one per pass of ?loop=2) and gaps are the source
    file's words about itself: the replay's recording has only its own trailer, at the end."""
    log, again = tmp_path / "run.log", tmp_path / "again.log"
    live, _ = build(parse_launch(["--hal", "sim://?seed=2", "--telemetry", "none", "--record", str(log), "--fast"]))
    live.run(cycles=20)
    live.backend.close()
    live.recorder.close(t=live.sensor_t)
    replay, _ = build(parse_launch(["--hal", f"replay://{log}?loop=2", "--telemetry", "none", "--record", str(again),
                                    "--fast"]))
    replay.run()
    replay.backend.close()
    replay.recorder.close(t=replay.sensor_t)
    types = [r["type"] for r in read_log(again)]
    assert types.count("recording") == 1 and types[-1] == "recording" and "gap" not in types
    assert types.count("odometry") == 2 * sum(r["type"] == "odometry" for r in read_log(log))


@pytest.mark.parametrize("url, message", [
    ("bogus://x", "unknown backend scheme 'bogus'"),
    ("sim://?seed=abc", "parameter 'seed' must be int"),
    ("sim://?sede=1", "unknown parameter(s) sede"),
    ("sim://?disturbance=meteor", "unknown disturbance 'meteor'"),
    ("sim://?scenario=dance", "unknown scenario 'dance'"),
    ("replay://", "no device or path (replay://path/to.log)"),
    ("replay:///nonexistent/run.log", "cannot open"),
    ("replay:///x.log?loop=0", "'loop' must be in 1..1000000"),
    ("serial://", "no device"),
    ("serial:///dev/does-not-exist?baud=115200", "cannot open"),
    ("serial:///dev/null?baud=fast", "parameter 'baud' must be int"),
])
def test_bad_urls_get_one_line_errors(field, url, message):
    with pytest.raises(Exception) as e:
        open_backend(url, field=field)
    assert message in str(e.value) and "\n" not in str(e.value)
    assert isinstance(e.value, (HalError,)) or type(e.value).__name__ == "LogError"


def test_scheduling_that_is_not_permitted_is_a_warning(monkeypatch):
    from onboard.runtime.loop import apply_scheduling

    def refuse(*_):
        raise PermissionError("not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    warnings = apply_scheduling(RuntimeConfig(realtime_priority=50, cpu_affinity=(4096,)))
    assert len(warnings) == 2 and all("\n" not in w for w in warnings)
    assert "cpu_affinity [4096] not applied" in warnings[0]
    assert "realtime_priority 50 not permitted" in warnings[1]
    assert apply_scheduling(RuntimeConfig()) == []


def test_replay_at_recorded_speed_follows_the_clock(field, tmp_path):
    from hal.replay_backend import ReplayBackend

    log = tmp_path / "run.log"
    backend = open_backend("sim://?seed=2", field=field)
    rec = Recorder(log, backend.header)
    for _ in range(90):  # 3 s
        for r in backend.poll():
            rec.put(r)
    rec.close(t=backend.sim.t)
    clock = FakeClock(t=50.0)
    replay = ReplayBackend(str(log), speed=2.0, clock=clock)
    first = replay.poll()  # t = 0: only what was recorded at time 0
    assert all(r["t"] <= 0.0 for r in first)
    clock.t += 0.5  # half a second at twice the speed: the first second of the log
    got = replay.poll()
    assert got and max(r["t"] for r in got) <= 1.0 and sum(r["type"] == "landmarks" for r in got) == 30
    clock.t += 10.0
    rest = replay.poll()
    assert replay.poll() == [] and replay.finished and rest[-1]["type"] == "recording"


def test_the_loop_gives_freed_heap_back_every_trim_every_cycles_in_its_slack(field):
    """launcher.heap_trimmer (glibc's malloc_trim) runs every TRIM_EVERY cycles, after the
    garbage collector, when the cycle left TRIM_SLACK; the loop's outputs are the same."""
    from onboard.runtime.launcher import build, heap_trimmer, parse_launch
    from onboard.runtime.loop import TRIM_EVERY

    trim = heap_trimmer()
    assert trim is not None  # glibc here
    trim()
    runtime, _ = build(parse_launch(["--hal", "sim://?seed=3", "--telemetry", "none"]))
    assert runtime.trim_heap is not None
    calls = []
    runtime.trim_heap = lambda: calls.append(runtime.cycles)
    clock = FakeClock()
    runtime.clock, runtime.sleep, runtime._t0 = clock, clock.sleep, clock()
    runtime.run(cycles=3 * TRIM_EVERY)
    runtime.backend.close()
    assert calls == [TRIM_EVERY, 2 * TRIM_EVERY, 3 * TRIM_EVERY]


def test_the_robots_process_never_loads_openssl():
    """`python -m onboard` keeps hashlib's OpenSSL binding out (onboard.without_openssl):
    3.3 MB of libcrypto resident otherwise, pulled in by numpy.random's `secrets`. A laser
    robot's map cache (sha256) still works, on Python's built-in hashes."""
    import subprocess
    import sys
    import time

    robot = subprocess.Popen([sys.executable, "-m", "onboard", "--hal", "sim://?map=corridor&seed=1",
                              "--seconds", "20", "--telemetry", "none", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        maps, end = "", time.monotonic() + 30
        while time.monotonic() < end and "_zmq" not in maps:  # until the loop's libraries are in
            time.sleep(0.2)
            maps = open(f"/proc/{robot.pid}/maps").read()
        time.sleep(1.0)
        maps = open(f"/proc/{robot.pid}/maps").read()
        assert robot.poll() is None, robot.stderr.read()
    finally:
        robot.terminate()
        robot.wait(timeout=10)
    assert "_multiarray_umath" in maps and "libcrypto" not in maps and "_hashlib" not in maps


class LaterOdometry(Backend):
    """A robot whose controller stamps odometry after the camera frame it rides with
    (a serial link: joints and odometry at 100 Hz, frames at 30)."""

    def __init__(self):
        self.t = 0.0

    def poll(self):
        self.t += 1 / 30
        return [{"type": "landmarks", "t": self.t, "observations": [{"landmark": "goal-yellow", "bearing": 0.1}]},
                {"type": "odometry", "t": self.t + 0.02, "dx": 0.001, "dy": 0.0, "dtheta": 0.0}]


def test_the_loops_own_records_are_never_stamped_before_the_records_before_them(field, tmp_path):
    """Export warned "1 messages were older than one before them" on every robot recording:
    stats were stamped with the last frame's time, after odometry stamped later."""
    log = tmp_path / "r.log"
    rt = RuntimeConfig(task="scan", telemetry="", stats_rate=5.0)
    recorder = Recorder(str(log), {"type": "header", "t": 0.0, "version": 1, "field": "paper"})
    clock = FakeClock()
    runtime = Runtime(LaterOdometry(), driver_of(Localizer(field, FilterConfig(), IDENTITY, seed=1)), rt,
                      BehaviourConfig(), Outputs(recorder=recorder), clock=clock, sleep=clock.sleep)
    runtime.run(cycles=90)
    runtime.close()
    records = list(read_log(log))[1:]
    kinds = {r["type"] for r in records}
    assert {"stats", "particles", "recording"} <= kinds
    assert all(b["t"] >= a["t"] for a, b in zip(records, records[1:]))


def test_a_simulators_work_is_timed_apart_from_the_robots_cycle(field):
    """With rendered frames the console reported the simulator's rendering as the robot's
    cycle time: the `sim` stage holds a simulator's poll, `hal` and `total` the robot's own."""
    backend = open_backend("sim://?seed=5&camera=frames", field=field)
    assert backend.simulated
    runtime = _runtime(field, backend, task="scan")
    stats = runtime.run(cycles=20)
    assert stats["sim_ms_median"] > 0 and stats["hal_ms_max"] == 0.0
    sim = runtime.timings["sim"].values()
    stages = sum(runtime.timings[s].values() for s in STAGES)
    assert (sim > 0).all()
    # the robot's cycle is its stages, the rendering not among them (the windows fill in step, one a cycle)
    assert np.allclose(runtime.timings["total"].values(), stages, rtol=0, atol=1e-9)
    assert not GarbageBackend().simulated  # a device's poll is the robot's own work
