"""Issue 9: every fault kind injected into the running loop (tools/commands/faults.py via
tools/commands/soak.py): no crash, nothing lost from the recording, and the counter that
should see the fault does."""

import pytest

from hal.devices.serial_backend import BACKOFF_MAX
from tools.commands.faults import EXTERNAL_FAULTS, FAULTS, RECORD_FAULTS, parse_spec
from tools.commands.soak import Soak


def _soak(spec, minutes=0.5, **kw):
    return Soak(minutes, parse_spec(spec, serial=kw.get("serial", False)), fast=not kw.get("serial", False),
                seed=kw.get("seed", 1), serial=kw.get("serial", False)).run()


# the counter each kind must move (beyond "no crash, nothing lost")
EFFECT = {  # the simulator gives one camera frame per cycle
    "frame-drop": lambda r: r["cycles"] - r["frames"] >= 0.5 * r["faults"]["frame-drop"],
    "camera-stall": lambda r: r["cycles"] - r["frames"] >= 10 * r["faults"]["camera-stall"],  # 1-3 s each, may overlap
    "clock-jump": lambda r: r["log_warning"] is None,  # the log reads back across the jumps
    "bad-odometry": lambda r: r["bad_records"] > 0,
    "unknown-landmark": lambda r: r["rejected_observations"] > 0,
    "bad-bearing": lambda r: r["rejected_observations"] > 0,
    "negative-distance": lambda r: r["bad_records"] > 0,  # fails validation at the boundary: the frame is skipped
    "garbage-record": lambda r: r["bad_records"] > 0,
    "hal-exception": lambda r: r["hal_errors"] > 0,
    "stalled-subscriber": lambda r: r["telemetry_sent"] >= r["cycles"],  # a pose every cycle: it never waited
    "subscription-flood": lambda r: r["telemetry_floods"] + r["telemetry_refused_subscriptions"] > 0,
    "connection-flood": lambda r: r["telemetry_refused_connections"] > 0,
    "camera-oversize": lambda r: r["camera_reconnects"] >= 1,
    "camera-multipart": lambda r: r["camera_reconnects"] >= 1,
    "disk-full": lambda r: r["record_errors"] >= 1 and r["records_dropped_counted"] > 0,
}
# attack processes take seconds of wall time: they are soaked in real time (slow; tests/test_attacks.py
# has a fast test of each attack itself)
ATTACKS = ("subscription-flood", "connection-flood", "camera-oversize", "camera-multipart")
IN_PROCESS = tuple(k for k in RECORD_FAULTS + EXTERNAL_FAULTS if k not in ATTACKS)


def _survived(r, kind, fired):
    assert r["faults"].get(kind, 0) >= fired
    assert r["crashes"] == 0, r["crash_messages"]
    assert r["records_lost"] == 0  # every record handed in is in the log or counted as dropped
    if kind != "disk-full":
        assert r["records_in_log"] == r["records_handed"]
    assert r["trailer"] is not None and r["trailer"]["dropped"] == r["records_dropped_counted"]
    assert EFFECT[kind](r), r


@pytest.mark.parametrize("kind", IN_PROCESS)
def test_each_fault_kind_is_survived(kind):
    _survived(_soak(f"{kind}:60"), kind, 2 if kind == "disk-full" else 10)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ATTACKS)
def test_each_attack_is_survived_in_real_time(kind):
    r = Soak(20 / 60, parse_spec(f"{kind}:30"), fast=False, seed=1).run()
    _survived(r, kind, 1)


def test_all_faults_at_once_and_the_estimate_recovers():
    r = _soak("all", minutes=1.0, seed=2)
    assert set(IN_PROCESS) <= set(r["faults"]) <= set(RECORD_FAULTS) | set(EXTERNAL_FAULTS)
    assert r["crashes"] == 0 and r["records_lost"] == 0
    assert r["worst_recovery_s"] is not None and r["worst_recovery_s"] < 15.0


def test_serial_link_faults_are_counted_and_survived():
    """Through the fake controller on a pty, in real time (20 s): bit flips and
    dropped bytes fail the CRC or the framing, a pulled cable is an outage."""
    seconds = 20.0
    soak = Soak(seconds / 60, parse_spec("bit-flip:40,byte-drop:40,link-loss:6,serial-flood:10", serial=True),
                fast=False, seed=1, serial=True)
    # the host opens the controller by a stable name (test_serial's yanked-link test: a pty plugged back
    # in under another number); by its /dev/pts path it reconnected only when the number came back
    assert soak.fake.device == soak.fake.link != soak.fake.path
    r = soak.run()
    assert r["crashes"] == 0 and r["records_lost"] == 0
    assert r["faults"].get("bit-flip", 0) > 0 and r["faults"].get("byte-drop", 0) > 0
    assert r["serial_bad_crc"] + r["serial_bad_cobs"] > 0
    # A flood shows only where its frames reach the loop: not while the cable is pulled, nor
    # in the run's last second. (The schedule is in loop time on a real-time link: which
    # faults fall where differs from run to run; floods that overlapped a cut failed this.)
    cuts = [(a, b) for a, b, k in soak.log.spans if k == "link-loss"]
    floods = [(a, b) for a, b, k in soak.log.spans if k == "serial-flood"]
    clear = [(a, b) for a, b in floods if a < seconds - 1.0 and not any(a <= d and c <= b for c, d in cuts)]
    if clear:
        assert r["serial_superseded"] > 0, (floods, cuts)
    if any(a < seconds - 1.0 for a, _ in cuts):
        assert r["serial_outages"] >= 1, cuts
    # The backend retries an unplugged port at most BACKOFF_MAX s apart, so a cable plugged back in
    # by then (with a second to spare) must be reconnected before the run ends; one plugged back
    # later need not be (the CI failure: a cut whose end was too close to the run's end).
    if any(b < seconds - BACKOFF_MAX - 1.0 for _, b in cuts):
        assert r["serial_reconnects"] >= 1, cuts


@pytest.mark.parametrize("spec, message", [
    ("teleport", "unknown fault"), ("bit-flip", "needs the serial link"), ("frame-drop:often", "rate must be"),
    ("frame-drop:-1", ">= 0"),
])
def test_bad_fault_specs(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_spec(spec)


def test_every_documented_kind_is_known():
    import tools.commands.faults

    for kind in FAULTS:
        assert kind in tools.commands.faults.__doc__


def test_a_soak_with_camera_frames_runs_vision_and_reports_its_memory(capsys):
    """--frames: the simulator renders frames and the loop's vision turns them into observations."""
    from tools.cli import main

    assert main(["soak", "--frames", "--serial"]) == 2  # the fake controller has no camera
    assert "--frames" in capsys.readouterr().err
    r = Soak(0.05, parse_spec("bad-bearing:60"), fast=True, frames=True).run()
    assert r["crashes"] == 0 and r["records_lost"] == 0 and r["frames"] >= 80
    assert 0 < r["memory_start_mb"] <= r["memory_cycle_max_mb"] <= r["peak_memory_mb"]


def test_a_soak_of_a_recording_runs_its_frames_through_the_faults(tmp_path, capsys):
    """--hal replay://LOG: the soak's loop on a robot's recording (no simulator in the
    process); the recording's own settings, vision on its frames."""
    from tools.cli import main

    log = tmp_path / "frames.log"
    assert main(["sim", "--seconds", "2", "--camera", "frames", "--record", str(log)]) == 0
    assert main(["soak", "--hal", f"replay://{log}", "--frames"]) == 2
    assert "--hal names the backend itself" in capsys.readouterr().err
    r = Soak(0.05, parse_spec("bad-bearing:60,garbage-record:60"), fast=True, hal=f"replay://{log}?loop=3").run()
    assert r["crashes"] == 0 and r["records_lost"] == 0 and r["frames"] >= 80
    assert sum(r["faults"].values()) >= 2
    assert 0 < r["memory_start_mb"] <= r["memory_cycle_max_mb"] <= r["peak_memory_mb"]
