"""The serial joint-controller protocol: framing, fuzzing, and the real serial
path end to end over a pseudo-terminal with the fake controller."""

import os
import time

import pytest

from conftest import driver_of
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.devices import serial_protocol as sp
from hal.registry import open_backend
from onboard.behaviour.behaviour import BehaviourConfig
from onboard.landmarks.config import FilterConfig
from onboard.runtime.config import RuntimeConfig
from onboard.landmarks.localizer import Localizer
from onboard.runtime.loop import Runtime
from tools.commands.fake_controller import FakeController


def test_crc_is_ccitt_false():
    assert sp.crc16_ccitt_false(b"123456789") == 0x29B1  # the catalogue's check value
    assert sp.crc16_ccitt_false(b"") == 0xFFFF


def test_cobs_known_vectors():
    assert sp.cobs_encode(b"") == b"\x01"
    assert sp.cobs_encode(b"\x00") == b"\x01\x01"
    assert sp.cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert sp.cobs_encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255)) + b"\x01"


@given(st.binary(max_size=1200))
def test_cobs_round_trip_has_no_zeros(data):
    enc = sp.cobs_encode(data)
    assert 0 not in enc and sp.cobs_decode(enc) == data


@given(st.lists(st.binary(max_size=300), max_size=20), st.integers(1, 64))
@settings(max_examples=200)
def test_reader_never_crashes_on_garbage(chunks, size):
    reader = sp.FrameReader()
    data = b"".join(chunks)
    for i in range(0, len(data), size):
        for msg_type, seq, payload in reader.feed(data[i:i + size]):
            assert msg_type in sp.NAMES and 0 <= seq < 256 and isinstance(payload, dict)


@given(st.lists(st.tuples(st.booleans(), st.dictionaries(st.text(max_size=5), st.floats(allow_nan=False), max_size=4)),
                min_size=1, max_size=40),
       st.integers(0, 2**32 - 1), st.integers(1, 50))
@settings(max_examples=150)
def test_every_corrupted_frame_is_counted(frames, salt, chunk):
    """Valid frames, some with one payload byte changed after the CRC: every good
    one is delivered, every bad one counted once, and each costs one sequence gap."""
    stream, good = b"", []
    for seq, (corrupt, payload) in enumerate(frames):
        frame = sp.encode_frame(sp.ODOMETRY, seq, payload)
        if corrupt:
            body = bytearray(sp.cobs_decode(frame[:-1]))
            k = 2 + (salt + seq) % (len(body) - 4)
            body[k] ^= 1 + (salt >> 8) % 255
            frame = sp.cobs_encode(bytes(body)) + sp.DELIMITER
        else:
            good.append(payload)
        stream += frame
    reader = sp.FrameReader()
    got = []
    for i in range(0, len(stream), chunk):
        got += [p for _, _, p in reader.feed(stream[i:i + chunk])]
    c = reader.counters
    n_bad = sum(corrupt for corrupt, _ in frames)
    assert got == good
    assert c.errors() == n_bad and c.bad_crc + c.bad_payload == n_bad
    first_good = next((i for i, (corrupt, _) in enumerate(frames) if not corrupt), None)
    last_good = max((i for i, (corrupt, _) in enumerate(frames) if not corrupt), default=None)
    if first_good is not None:
        lost_between = sum(corrupt for corrupt, _ in frames[first_good:last_good + 1])
        assert c.sequence_gaps == lost_between


def test_empty_frames_are_skipped_not_counted():
    """Delimiters in a row (the host ends a command it wrote in part with one) are no error."""
    reader = sp.FrameReader()
    got = reader.feed(b"\x00\x00" + sp.encode_frame(sp.WALK_COMMAND, 7, {"vx": 0.1}) + b"\x00")
    assert [(t, seq) for t, seq, _ in got] == [(sp.WALK_COMMAND, 7)] and reader.counters.errors() == 0


def test_oversize_and_unknown_frames_are_counted():
    reader = sp.FrameReader()
    junk = b"\x07" * (sp.MAX_FRAME + 10) + b"\x00"
    unknown = sp.encode_frame(0x7E, 0, {"a": 1})
    ok = sp.encode_frame(sp.HEARTBEAT, 1, {"t": 1.0})
    assert reader.feed(junk + unknown + ok) == [(sp.HEARTBEAT, 1, {"t": 1.0})]
    assert reader.counters.oversize == 1 and reader.counters.unknown_type == 1


def _serial_runtime(field, calibration, url, task="figure-8"):
    backend = open_backend(url, field=field)
    rt = RuntimeConfig(task=task, telemetry="")
    return Runtime(backend, driver_of(Localizer(field, FilterConfig(), calibration, seed=1)), rt, BehaviourConfig())


def test_end_to_end_over_a_pty(field, calibration):
    """The loop localizes from a controller on a real serial device (a pty, through
    pyserial), and its walk commands reach the controller."""
    with FakeController(field, seed=3, pose=(-1.0, 0.5, 0.0), corrupt=0.02) as fake:
        runtime = _serial_runtime(field, calibration, f"serial://{fake.device}?baud=115200")
        runtime.run(cycles=450)  # 15 s at 30 Hz
        stats = runtime.stats()
        runtime.backend.close()
    assert stats["frames"] > 350  # camera frames that arrived over the link
    assert fake.commands > 400 and fake.command != (0.0, 0.0, 0.0)
    tx, ty, _ = runtime.truth
    assert ((runtime.estimate.x - tx) ** 2 + (runtime.estimate.y - ty) ** 2) ** 0.5 < 0.35
    assert stats["serial_bad_crc"] + stats["serial_bad_payload"] >= 1  # the injected corruption was seen
    assert stats["serial_bad_crc"] + stats["serial_bad_payload"] <= fake.corrupted
    assert stats["bad_records"] == 0 and stats["serial_outages"] == 0


def test_yanked_link_recovers(field, calibration, tmp_path):
    link = tmp_path / "ttyROBOT"
    with FakeController(field, seed=4, link=str(link)) as fake:
        runtime = _serial_runtime(field, calibration, f"serial://{link}?timeout=0.3", task="scan")
        runtime.run(cycles=60)
        frames_before = runtime.driver.frames
        old_pty = fake.path
        fake.yank()
        runtime.run(cycles=runtime.cycles + 60)  # 2 s unplugged: the loop runs on (and let go of the pty)
        during = runtime.stats()
        taken = os.openpty()  # the freed /dev/pts number goes to someone else meanwhile (CI's other tests)
        fake.restore()
        assert fake.path != old_pty  # plugged back in under another number: only the link finds it
        deadline = time.monotonic() + 10
        while runtime.stats()["serial_reconnects"] == 0 and time.monotonic() < deadline:
            runtime.run(cycles=runtime.cycles + 15)
        frames_at_reconnect = runtime.driver.frames
        runtime.run(cycles=runtime.cycles + 60)
        after = runtime.stats()
        runtime.backend.close()
        for fd in taken:
            os.close(fd)
    assert frames_before > 30
    assert during["serial_outages"] == 1 and during["serial_link_alive"] == 0 and during["cycles"] == 120
    assert after["serial_reconnects"] == 1 and after["serial_outage_seconds"] >= 1.5
    assert runtime.driver.frames > frames_at_reconnect + 30  # data flows again
    assert after["hal_errors"] == 0


def test_a_second_process_on_one_controller_is_refused_not_split():
    """The port is locked: a `deploy check` beside the running service cannot steal half its frames."""
    import os

    from hal.registry import open_backend
    from onboard.errors import HalError

    master, slave = os.openpty()
    path = os.ttyname(slave)
    first = open_backend(f"serial://{path}")
    try:
        with pytest.raises(HalError, match="another process has it open: is the service running"):
            open_backend(f"serial://{path}")
    finally:
        first.close()
        os.close(master)
        os.close(slave)


def test_a_clean_stop_says_it_stopped_not_that_the_link_is_down(field, capsys):
    """The last console line of a run came after its devices were closed, and read
    `serial link DOWN (outages 0...)` in a journal, like a fault."""
    from tools.cli import main
    from tools.commands.fake_controller import FakeController

    with FakeController(field, seed=1) as fake:
        assert main(["run", "--hal", f"serial://{fake.device}", "--cycles", "30", "--telemetry", "none",
                     "--quiet"]) == 0
    out = capsys.readouterr().out.strip().splitlines()[-1]
    assert out.startswith("stopped after cycle 30:") and "serial link closed (stopped; outages 0" in out
    assert "DOWN" not in out
