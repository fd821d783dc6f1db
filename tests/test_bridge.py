"""Issue 22: `legged-mcl bridge foxglove`: a client speaking the Foxglove WebSocket
protocol (`websockets`, subprotocol foxglove.sdk.v1) receives the advertised
channels and their messages from a running robot on loopback, each message valid
against its channel's schema."""

import base64
import json
import struct
import threading
import time

import msgpack
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install -e '.[tools]')")
websockets_sync = pytest.importorskip("websockets.sync.client", reason="websockets not installed (pip install -e '.[dev]')")

from onboard.runtime.launcher import build, parse_launch  # noqa: E402
from tools.commands.bridge_cmd import FoxgloveBridge  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"  # the SDK server's name for the Foxglove WebSocket protocol (formerly foxglove.websocket.v1)
EXPECTED = {"/foxglove/estimate": "foxglove.PoseInFrame", "/foxglove/truth": "foxglove.PoseInFrame",
            "/foxglove/particles": "foxglove.PosesInFrame", "/foxglove/observations": "foxglove.SceneUpdate",
            "/foxglove/scene": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransforms",
            "/estimate": "legged_mcl.estimate", "/stats": "legged_mcl.stats"}


def _bridged(hal, want):
    """A robot on `hal` (its loop on a thread), the bridge (relaying on another) and a
    client of it, until the client has what it wants: (bridge, channels, messages)."""
    runtime, _ = build(parse_launch(["--hal", hal, "--telemetry", "tcp://127.0.0.1:*", "--fast"]))
    bridge = FoxgloveBridge(runtime.telemetry.endpoint, port=0)
    stop = threading.Event()

    def robot():
        while not stop.is_set():
            runtime.run(cycles=runtime.cycles + 15)

    def relay():
        while not stop.is_set():
            bridge.poll(20)

    threads = [threading.Thread(target=robot, daemon=True), threading.Thread(target=relay, daemon=True)]
    for th in threads:
        th.start()
    try:
        channels, got = _client(bridge.port, want)
    finally:
        stop.set()
        for th in threads:
            th.join(timeout=5)
        bridge.close()
        runtime.backend.close()
        runtime.telemetry.close()
    return bridge, channels, got


def _client(port, want, seconds=20.0):
    """Connect, subscribe to every advertised channel, and collect messages until every
    topic of `want` has sent some: ({topic: channel}, {topic: [decoded messages]})."""
    from websockets.sync.client import connect

    channels, by_sub, got = {}, {}, {}
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (set(want) <= {t for t, m in got.items() if m}):
            try:
                msg = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        channels[ch["topic"]] = ch
                        sid = len(by_sub) + 1
                        by_sub[sid] = ch["topic"]
                        subs.append({"id": sid, "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif msg[0] == 0x01:  # MessageData: opcode, u32 subscription id, u64 log time, payload
                sid, ns = struct.unpack_from("<IQ", msg, 1)
                got.setdefault(by_sub[sid], []).append((ns, json.loads(msg[13:])))
    return channels, got


def test_a_foxglove_client_receives_a_running_robots_channels_and_messages():
    from jsonschema import Draft202012Validator

    bridge, channels, got = _bridged("sim://?seed=2&scenario=figure-8&camera=frames",  # frames: the thumbnail
                                     EXPECTED | {"/foxglove/thumbnail": "foxglove.RawImage"})
    for topic, schema_name in EXPECTED.items():
        ch = channels[topic]
        assert (ch["schemaName"], ch["encoding"], ch["schemaEncoding"]) == (schema_name, "json", "jsonschema"), topic
        validator = Draft202012Validator(json.loads(ch["schema"]))
        assert got[topic], topic
        for _, message in got[topic]:
            assert not list(validator.iter_errors(message)), topic
    pose = got["/foxglove/estimate"][-1][1]
    assert pose["frame_id"] == "field" and set(pose["pose"]["position"]) == {"x", "y", "z"}
    landmarks = {t["text"] for t in got["/foxglove/scene"][0][1]["entities"][0]["texts"]}
    assert len(landmarks) == 6
    thumb = got["/foxglove/thumbnail"][-1][1]
    assert channels["/foxglove/thumbnail"]["schemaName"] == "foxglove.RawImage"
    assert (thumb["width"], thumb["height"], thumb["encoding"]) == (52, 40, "rgb8")
    assert len(base64.b64decode(thumb["data"])) == 52 * 40 * 3
    assert bridge.bad == 0 and bridge.received > 0


def test_a_laser_robots_scans_reach_foxglove():
    _, channels, got = _bridged("sim://?map=corridor&seed=1",
                                {"/foxglove/scan": "foxglove.LaserScan", "/foxglove/scene": "foxglove.SceneUpdate"})
    scan = got["/foxglove/scan"][-1][1]
    assert channels["/foxglove/scan"]["schemaName"] == "foxglove.LaserScan" and scan["frame_id"] == "laser"
    assert len(scan["ranges"]) > 10 and scan["end_angle"] > scan["start_angle"]
    world = got["/foxglove/scene"][0][1]["entities"][0]
    assert world["cubes"] and world["texts"]  # walls and labelled markers


def test_garbage_on_the_telemetry_is_counted_not_fatal():
    bridge = FoxgloveBridge("tcp://127.0.0.1:1", port=0)
    try:
        assert not bridge.handle([b"pose", b"\xc1"])  # not msgpack
        assert not bridge.handle([b"pose", b"\x81\xa1x\x01"])  # a map without a time or y
        assert not bridge.handle([b"pose"])
        pose = {"x": 1.0, "y": 2.0, "theta": 0.5, "confidence": 1.0}
        assert not bridge.handle([b"pose", msgpack.packb(dict(pose, t=float("inf")))])  # a time JSON cannot hold
        assert not bridge.handle([b"pose", msgpack.packb(pose), b"inf"])
        assert bridge.handle([b"pose", msgpack.packb(dict(pose, t=3.0))])
        assert bridge.bad == 5 and bridge.received == 1
    finally:
        bridge.close()


def test_the_live_conversion_never_crashes_on_garbage():
    """Whatever a (hostile) robot sends on a known topic gives Foxglove messages or a
    ValueError (counted as bad), never another exception."""
    from hypothesis import given, settings, strategies as st

    from tools.foxglove.live import TOPICS, LiveScene

    scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                        st.text(max_size=8), st.binary(max_size=8))
    def nested(inner):
        return st.one_of(st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=6), inner, max_size=6))

    values = st.recursive(scalars, nested, max_leaves=20)
    keys = st.sampled_from(["x", "y", "theta", "confidence", "landmark", "bearing", "distance", "ranges",
                            "angle_min", "angle_increment", "reflector", "width", "height", "classes", "names",
                            "field", "map", "robot", "safety_state", "stage", "error", "cycle"])
    payloads = st.dictionaries(keys, values, max_size=10)

    from onboard.runtime import telemetry

    @settings(max_examples=200, deadline=None)
    @given(st.sampled_from(telemetry.TOPICS), payloads, st.floats(-1e12, 1e12))
    def convert(topic, payload, t):
        scene = LiveScene()
        try:
            out = scene.messages(topic, payload, t)
        except ValueError:
            return
        for fox_topic, schema, data in out:  # what the bridge sends: a topic it serves, JSON, finite numbers only
            assert TOPICS[fox_topic] == schema
            json.loads(data, parse_constant=lambda c: pytest.fail(f"{topic}: {c} in {data[:80]}"))

    convert()


def test_the_command_says_when_nothing_arrived_and_refuses_bad_options(capsys):
    from tools.cli import main

    assert main(["bridge", "foxglove", "tcp://127.0.0.1:1", "--port", "0", "--seconds", "0.3"]) == 1
    captured = capsys.readouterr()
    assert "serving tcp://127.0.0.1:1 to Foxglove at ws://127.0.0.1:" in captured.out
    assert "no telemetry received from tcp://127.0.0.1:1" in captured.err
    assert main(["bridge", "foxglove", "tcp://127.0.0.1:1", "--port", "70000"]) == 2
    assert "--port must be in 0..65535" in capsys.readouterr().err
    assert main(["bridge", "foxglove", "not-an-endpoint", "--port", "0", "--seconds", "0.1"]) == 2
    assert "cannot connect" in capsys.readouterr().err
