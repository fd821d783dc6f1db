"""The SICK S300 telegram parser and driver, on constructed telegrams (no scanner here)."""

import os
import time
import tty

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.devices import sicks300 as s3
from hal.registry import open_backend


def _scan(seed):
    rng = np.random.default_rng(seed)
    return np.round(rng.uniform(0.1, 30.0, s3.BEAMS), 2), rng.random(s3.BEAMS) < 0.05


@pytest.mark.parametrize("version, size_from", [((1, 2), 4), ((1, 3), 8)])
def test_round_trip_for_both_size_conventions(version, size_from):
    ranges, refl = _scan(1)
    t = s3.build_telegram(ranges, refl, scan_number=70000, telegram_number=12, version=version, size_from=size_from)
    assert len(t) == s3.TELEGRAM_BYTES and t[:4] == s3.HEADER and t[8] == 0xFF and t[20:22] == b"\xbb\xbb"
    assert s3.crc16_ccitt_false(t[4:-2]) == int.from_bytes(t[-2:], "little")  # stored low byte first
    reader = s3.S300Reader()
    (scan,) = reader.feed(t)
    np.testing.assert_allclose(scan.ranges, ranges)
    np.testing.assert_array_equal(scan.reflector, refl)
    assert (scan.scan_number, scan.telegram_number, scan.address) == (70000, 12, 7)
    assert s3.ANGLES[0] == pytest.approx(np.radians(-135)) and s3.ANGLES[-1] == pytest.approx(np.radians(135))


def test_corrupted_telegrams_and_garbage_are_counted_and_skipped():
    good = [s3.build_telegram(*_scan(k), scan_number=k) for k in range(4)]
    bad = bytearray(good[1])
    bad[500] ^= 0x40  # one data bit flipped: the CRC fails
    stream = b"\x13\x37garbage" + good[0] + bytes(bad) + b"\x00\x00\x00" + good[2] + good[3][:700]
    reader = s3.S300Reader()
    got = []
    rng = np.random.default_rng(0)
    pos = 0
    while pos < len(stream):  # arbitrary chunking, as a serial port delivers
        n = int(rng.integers(1, 300))
        got += reader.feed(stream[pos:pos + n])
        pos += n
    assert [g.scan_number for g in got] == [0, 2]
    assert reader.counters.crc_failures == 1 and reader.counters.skipped_bytes >= 9
    got += reader.feed(good[3][700:])  # the rest of the last telegram arrives
    assert [g.scan_number for g in got] == [0, 2, 3]


@given(st.binary(max_size=3000))
@settings(max_examples=200)
def test_the_parser_never_crashes_on_garbage(data):
    reader = s3.S300Reader()
    for i in range(0, len(data), 97):
        for scan in reader.feed(data[i:i + 97]):
            assert scan.ranges.shape == (s3.BEAMS,)


def test_the_driver_reads_scans_from_a_serial_device():
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        backend = open_backend(f"sicks300://{os.ttyname(slave)}?baud=500000")
        ranges, refl = _scan(5)
        os.write(master, s3.build_telegram(ranges, refl, scan_number=9) + b"\x01\x02")
        deadline, recs = time.monotonic() + 5, []
        while not recs and time.monotonic() < deadline:
            time.sleep(0.05)
            recs = backend.poll()
        backend.close()
    finally:
        os.close(master)
        os.close(slave)
    (rec,) = recs
    assert rec["type"] == "scan" and rec["scan_number"] == 9 and len(rec["ranges"]) == s3.BEAMS
    np.testing.assert_allclose(rec["ranges"], ranges)
    assert rec["angle_increment"] == pytest.approx(np.radians(0.5))
    assert backend.status()["s300_scans"] == 1
