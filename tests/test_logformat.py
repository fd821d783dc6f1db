"""The log format: round trip, validation with one-line errors, garbage never crashes."""

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.errors import LogError
from onboard.logs.log_format import LogWriter, read_log, validate_record

HEADER = {"type": "header", "t": 0.0, "version": 1, "field": "paper", "source": "sim"}


def write(path, records):
    with LogWriter(path) as w:
        for r in records:
            w.write(r)
    return path


def good_records():
    return [
        HEADER,
        {"type": "odometry", "t": 0.033, "dx": 0.01, "dy": 0.0, "dtheta": 0.001},
        {"type": "truth", "t": 0.033, "x": 0.0, "y": 0.0, "theta": 0.0},
        {"type": "landmarks", "t": 0.033, "observations": [
            {"landmark": "goal-blue", "bearing": 0.1, "distance": 2.0, "confidence": 0.9},
            {"landmark": "goal-yellow", "bearing": -3.0, "distance": None},
        ]},
        {"type": "joints", "t": 0.04, "joints": {"head_pan": 0.1, "lf_1": -0.2}},
        {"type": "scan", "t": 0.04, "angle_min": -0.1, "angle_increment": 0.1, "ranges": [1.0, 0.0],
         "reflector": [0, 1]},
        {"type": "future-sensor", "t": 0.05, "values": [1.0]},  # an unknown type: passed through
    ]


def test_round_trip(tmp_path):
    recs = good_records()
    assert list(read_log(write(tmp_path / "a.log", recs))) == recs


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"type": "odometry", "t": 1.0, "dx": "fast", "dy": 0, "dtheta": 0}, "record 1 (odometry, t=1.000): field 'dx' must be a number"),
        ({"type": "odometry", "t": 1.0, "dx": math.nan, "dy": 0, "dtheta": 0}, "field 'dx' is not finite"),
        ({"type": "odometry", "t": 1.0, "dx": 0, "dy": 0}, "missing field 'dtheta'"),
        ({"type": "truth", "t": math.inf, "x": 0, "y": 0, "theta": 0}, "record 1 (truth): field 't' is not finite"),
        ({"type": "landmarks", "t": 1.0, "observations": {}}, "'observations' must be a list"),
        ({"type": "scan", "t": 1.0, "angle_min": 0, "angle_increment": 0.1, "ranges": [1.0], "reflector": []},
         "1 ranges but 0 reflector flags"),
        ({"type": "scan", "t": 1.0, "angle_min": 0, "angle_increment": 0.1, "ranges": [-1.0], "reflector": [0]},
         "ranges[0] must be a number in [0, 10000] m or inf"),
        ({"type": "scan", "t": 1.0, "angle_increment": 0.1, "ranges": [], "reflector": []}, "missing field 'angle_min'"),
        ({"type": "landmarks", "t": 1.0, "observations": [{"landmark": 3.5, "bearing": 0}]}, "observations[0]: field 'landmark' must be a landmark id"),
        ({"type": "landmarks", "t": 1.0, "observations": [{"landmark": "a", "bearing": 0, "distance": -1}]}, "'distance' is negative"),
        ({"type": "landmarks", "t": 1.0, "observations": [{"landmark": "a", "bearing": 0, "confidence": 2}]}, "'confidence' must be in [0, 1]"),
        ({"t": 1.0}, "record 1: missing or non-string 'type'"),
        ([1, 2], "record 1: not a map"),
        (HEADER, "a header may only come first"),
        ({"type": "joints", "t": 1.0, "joints": [0.1]}, "field 'joints' must be a map"),
        ({"type": "joints", "t": 1.0, "joints": {"lf_1": "up"}}, "joints: field 'lf_1' must be a number"),
    ],
)
def test_bad_records_name_record_and_field(tmp_path, bad, message):
    path = write(tmp_path / "bad.log", [HEADER, bad])
    got = []
    with pytest.raises(LogError) as e:
        for r in read_log(path):
            got.append(r)
    assert message in str(e.value) and str(path) in str(e.value) and "\n" not in str(e.value)
    assert got == [HEADER]  # what came before is delivered


def test_header_checks(tmp_path):
    with pytest.raises(LogError, match="first record must be the header"):
        list(read_log(write(tmp_path / "a.log", good_records()[1:])))
    with pytest.raises(LogError, match="unsupported log version 2"):
        list(read_log(write(tmp_path / "b.log", [dict(HEADER, version=2)])))
    with pytest.raises(LogError, match="empty log"):
        list(read_log(write(tmp_path / "c.log", [])))
    with pytest.raises(LogError, match="cannot open"):
        list(read_log(tmp_path / "missing.log"))


def test_truncated_log_yields_complete_records_then_errors(tmp_path):
    path = write(tmp_path / "t.log", good_records())
    data = path.read_bytes()
    path.write_bytes(data[:-5])
    got = []
    last = len(good_records()) - 1
    with pytest.raises(LogError, match=f"truncated: record {last} at byte"):
        for r in read_log(path):
            got.append(r)
    assert got == good_records()[:last]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_garbage_bytes_only_raise_log_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("g") / "g.log"
    path.write_bytes(data)
    try:
        for _ in read_log(path):
            pass
    except LogError:
        pass


json_like = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["type", "t", "dx", "dy", "dtheta", "x", "y", "theta", "observations",
                                        "version", "field"]), json_like, max_size=8),
       st.sampled_from(["odometry", "truth", "landmarks", "header", None]), st.integers(0, 3))
def test_mutated_records_only_raise_log_error(rec, kind, index):
    if kind is not None:
        rec = dict(rec, type=kind)
    try:
        validate_record(rec, index)
    except LogError:
        pass


def test_hostile_length_field_is_refused(tmp_path):
    # a bin header claiming 2 GiB: refused without allocating it
    path = tmp_path / "h.log"
    path.write_bytes(msgpack.packb(HEADER) + b"\xc6\x80\x00\x00\x00" + b"x" * 10)
    with pytest.raises(LogError):
        list(read_log(path))


def test_reading_holds_about_one_record_not_megabytes(tmp_path):
    # The replay backend reads a robot's log in the loop's process: msgpack's default
    # read-ahead (1 MB reads, its buffer grown to 4 MB) was 2-3 MB of the loop's memory.
    import tracemalloc

    blob = bytes(range(256)) * 400  # 100 kB: a camera frame's size
    path = write(tmp_path / "frames.log", [HEADER] + [{"type": "future-sensor", "t": 0.03 * i, "data": blob}
                                                     for i in range(1, 80)])
    tracemalloc.start()
    try:
        n = sum(1 for _ in read_log(path))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert n == 80
    assert peak < 8 * len(blob), f"{peak} bytes traced reading 100 kB records"
