"""Telemetry over ZMQ: every topic arrives and decodes; no subscriber, or one
that never reads, cannot slow the loop."""

import time

import msgpack
import numpy as np
import pytest
import zmq
from conftest import driver_of, FakeClock

from hal.registry import open_backend
from onboard.behaviour.behaviour import BehaviourConfig
from onboard.landmarks.config import FilterConfig
from onboard.runtime.config import RuntimeConfig
from onboard.landmarks.localizer import Localizer
from onboard.runtime.loop import Outputs, Runtime
from onboard.runtime.telemetry import SCHEMA_VERSION, TOPICS, Telemetry
from onboard.runtime.telemetry import decode
from onboard.errors import ConfigError


def _runtime(field, telemetry, hal="sim://?seed=2", **runtime):
    """A runtime on a fake clock publishing to `telemetry` (`runtime`: [runtime] keys over the tests' rates)."""
    clock = FakeClock()
    rt = RuntimeConfig(telemetry="", **({"particles_rate": 5.0, "stats_rate": 2.0, "static_every": 1.0} | runtime))
    return Runtime(open_backend(hal, field=field), driver_of(Localizer(field, FilterConfig(), seed=1)), rt,
                   BehaviourConfig(), Outputs(telemetry=telemetry, static={"field": field.to_dict()}), clock=clock,
                   sleep=clock.sleep)


def _publisher_and_subscriber(framing="two-part"):
    """A local publisher and a subscriber to everything, past the slow-joiner handshake."""
    tel = Telemetry("tcp://127.0.0.1:*", hwm=1000, framing=framing)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.RCVHWM, 10000)
    sub.connect(tel.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    settle(tel)
    return tel, sub


def settle(tel, seconds=0.3):
    """What the loop does every cycle, for a while: subscribers admitted and subscribed."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        tel.serve()
        time.sleep(0.01)


def test_a_subscriber_receives_and_decodes_every_topic(field):
    tel, sub = _publisher_and_subscriber()
    runtime = _runtime(field, tel)
    runtime.run(cycles=90)  # 3 s of loop time
    got = {}
    while sub.poll(200):
        topic, payload, t = decode(sub.recv_multipart())
        got.setdefault(topic, []).append((payload, t))
    sub.close(0)
    tel.close()
    assert set(got) == set(TOPICS) - {"thumbnail", "error", "scan"}  # no vision, no scanner, no bug in this run
    assert len(got["pose"]) == len(got["observations"]) == 90
    assert 14 <= len(got["particles"]) <= 16 and 5 <= len(got["stats"]) <= 7 and 3 <= len(got["static"]) <= 4
    pose, t = got["pose"][-1]
    assert pose["schema"] == SCHEMA_VERSION and {"x", "y", "theta", "confidence"} <= set(pose)
    assert t == runtime.sensor_t
    particles, _ = got["particles"][-1]
    assert len(particles["x"]) == 100 and particles["n"] == 400
    assert all(isinstance(v, (int, float)) for v in got["stats"][-1][0].values())  # plottable as it is
    assert got["static"][0][0]["field"]["name"] == "paper"
    truth, _ = got["truth"][-1]
    assert set(truth) == {"x", "y", "theta", "schema", "t"}


def _plottable(value):
    number = (int, float)
    return (isinstance(value, number) and not isinstance(value, bool)) or (
        isinstance(value, list) and all(isinstance(v, number) and not isinstance(v, bool) for v in value))


def plotjuggler_receive(sub):
    """One message received the way PlotJuggler's ZMQ plugin receives it: one receive per
    part, the payload copied out before the next receive (the fix its PR #1416 makes;
    the released 3.10-3.17 read the payload from the buffer the timestamp then reuses).
    (topic, payload bytes, the timestamp part or None)."""
    topic = sub.recv()
    payload = timestamp = None
    if sub.getsockopt(zmq.RCVMORE):
        payload = bytes(sub.recv(copy=False).buffer)  # a copy: the next receive may reuse the buffer
        if sub.getsockopt(zmq.RCVMORE):
            timestamp = sub.recv()
    while sub.getsockopt(zmq.RCVMORE):  # PlotJuggler drains (ignores) any further parts
        sub.recv()
    return topic.decode("ascii"), payload, timestamp


@pytest.mark.parametrize("framing", ["two-part", "three-part"])
def test_plottable_topics_decode_in_both_framings_for_plotjuggler(field, framing):
    """PlotJuggler's ZMQ subscriber with its msgpack parser: [topic, payload] with the
    time in the payload (`t`), or a third part with the time as ASCII float seconds; and
    payloads of numbers and lists of numbers (no raw bytes, no nesting) on every topic but
    `static`. Every message decodes, in order, with the loop's sensor time."""
    tel, sub = _publisher_and_subscriber(framing)
    runtime = _runtime(field, tel)
    runtime.run(cycles=60)
    seen, poses = set(), []
    while sub.poll(200):
        topic, payload, timestamp = plotjuggler_receive(sub)
        assert (timestamp is not None) == (framing == "three-part")
        body = msgpack.unpackb(payload, raw=False)
        t = float(timestamp.decode("ascii")) if timestamp is not None else body["t"]
        assert t == pytest.approx(body["t"], abs=1e-6)
        seen.add(topic)
        if topic == "pose":
            poses.append(t)
        if topic != "static":
            bad = {k: v for k, v in body.items() if not _plottable(v)}
            assert not bad, (topic, bad)
    sub.close(0)
    tel.close()
    assert {"pose", "particles", "observations", "stats", "truth"} <= seen
    assert len(poses) == 60 and poses == sorted(poses) and poses[-1] == pytest.approx(runtime.sensor_t, abs=1e-6)


def test_an_unknown_framing_is_a_config_error():
    with pytest.raises(ConfigError, match="framing"):
        Telemetry("tcp://127.0.0.1:*", framing="four-part")
    with pytest.raises(ValueError, match="telemetry_framing"):
        RuntimeConfig(telemetry_framing="3").validate()


def _telemetry_stage_ms(field, telemetry, cycles=300):
    runtime = _runtime(field, telemetry)
    runtime.run(cycles=cycles)
    return np.median(runtime.timings["telemetry"].values()) * 1e3, runtime


def test_no_subscriber_or_a_stalled_one_cannot_slow_the_loop(field):
    alone = Telemetry("tcp://127.0.0.1:*", hwm=16)
    base_ms, _ = _telemetry_stage_ms(field, alone)
    alone.close()

    stalled_pub = Telemetry("tcp://127.0.0.1:*", hwm=16)
    stalled = zmq.Context.instance().socket(zmq.SUB)
    stalled.setsockopt(zmq.RCVHWM, 1)
    stalled.setsockopt(zmq.RCVBUF, 4096)
    stalled.setsockopt(zmq.LINGER, 0)
    stalled.connect(stalled_pub.endpoint)
    stalled.setsockopt(zmq.SUBSCRIBE, b"")  # ... and never reads
    settle(stalled_pub)
    stalled_ms, runtime = _telemetry_stage_ms(field, stalled_pub, cycles=600)
    stalled.close(0)
    stalled_pub.close()
    assert runtime.cycles == 600
    # the publisher's queue fills and further messages are dropped without waiting
    assert stalled_ms < 3 * base_ms + 0.5


def test_vision_publishes_a_thumbnail(field):
    tel = Telemetry("tcp://127.0.0.1:*", hwm=1000)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(tel.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"thumbnail")
    everything = zmq.Context.instance().socket(zmq.SUB)  # "": every topic but the opt-in thumbnail
    everything.setsockopt(zmq.LINGER, 0)
    everything.setsockopt(zmq.RCVHWM, 10000)
    everything.connect(tel.endpoint)
    everything.setsockopt(zmq.SUBSCRIBE, b"")
    settle(tel)
    _runtime(field, tel, "sim://?seed=2&camera=frames", thumbnail_rate=2.0).run(cycles=60)
    got = []
    while sub.poll(300):
        got.append(decode(sub.recv_multipart()))
    topics = set()
    while everything.poll(100):
        topics.add(decode(everything.recv_multipart())[0])
    sub.close(0)
    everything.close(0)
    tel.close()
    assert "pose" in topics and "thumbnail" not in topics
    assert 3 <= len(got) <= 5
    _, thumb, _ = got[-1]
    assert (thumb["width"], thumb["height"]) == (52, 40) and len(thumb["classes"]) == 52 * 40
    assert thumb["names"][0] == "unknown" and "green" in thumb["names"]


def test_a_laser_robot_publishes_its_scans():
    """`scan`: every scan, evenly strided beams that returned (for live views)."""
    from onboard.runtime.launcher import build, parse_launch

    runtime, _ = build(parse_launch(["--hal", "sim://?map=corridor&seed=1", "--telemetry", "tcp://127.0.0.1:*",
                                     "--fast"]))
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.RCVHWM, 10000)
    sub.connect(runtime.telemetry.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"scan")
    settle(runtime.telemetry)
    try:
        runtime.run(cycles=20)
        scans = []
        while sub.poll(200):
            topic, payload, _ = decode(sub.recv_multipart())
            scans.append(payload)
    finally:
        sub.close(0)
        runtime.backend.close()
        runtime.telemetry.close()
    assert len(scans) >= 5 and {topic} == {"scan"}
    s = scans[-1]
    assert 0 < len(s["ranges"]) == len(s["reflector"]) <= 90 and s["beams"] >= len(s["ranges"])
    assert all(0 <= r <= 30 for r in s["ranges"]) and any(r > 0 for r in s["ranges"])
    from onboard.laser.config import ScannerSpec  # what sim://?map= simulates without a robot config

    spec, stride = ScannerSpec(), -(-s["beams"] // 90)
    assert s["beams"] == spec.beams and len(s["ranges"]) == -(-spec.beams // stride)
    assert s["angle_min"] == pytest.approx(spec.angle_min) and s["angle_increment"] == pytest.approx(
        spec.angle_increment * stride)
    assert all(_plottable(v) for v in s.values())


def test_the_plotjuggler_layout_plots_series_the_robot_sends(field):
    """docs/plotjuggler-layout.xml: every curve is `<topic>/<key>` of a number the robot
    publishes (on a robot with vision, for vision_ms)."""
    import xml.etree.ElementTree as ET
    from pathlib import Path

    root = ET.parse(Path(__file__).resolve().parents[1] / "docs" / "plotjuggler-layout.xml").getroot()
    curves = [c.get("name") for c in root.iter("curve")]
    assert {"pose/x", "pose/error", "pose/confidence", "stats/total_ms_median"} <= set(curves)
    tel, sub = _publisher_and_subscriber()
    _runtime(field, tel, "sim://?seed=2&camera=frames").run(cycles=40)
    last = {}
    while sub.poll(200):
        topic, payload, _ = decode(sub.recv_multipart())
        last[topic] = payload
    sub.close(0)
    tel.close()
    for curve in curves:
        topic, key = curve.split("/", 1)
        assert _plottable(last[topic][key]), curve
