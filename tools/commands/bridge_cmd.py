"""`legged-mcl bridge foxglove tcp://ROBOT:5556 [--port 8765]`: a robot's telemetry,
live in Foxglove. Off-board: it subscribes to the robot's telemetry (every topic
and the opt-in thumbnail; the robot sends nothing new) and serves it over the
Foxglove WebSocket protocol (the foxglove-sdk's server) with the schemas `export
--mcap` writes (tools.foxglove.live). In Foxglove: *Open connection* -> *Foxglove
WebSocket* -> ws://HOST:PORT, then open docs/foxglove-layout.json.

A message the bridge cannot decode or convert is counted (`bad`), never fatal; the
summary line every `--every` seconds says what arrived and how many clients are connected.
"""

import json
import math
import sys
import time

from onboard.errors import LeggedMclError

PROTOCOLS = ("foxglove",)


def add_arguments(p):
    p.add_argument("protocol", choices=PROTOCOLS, help="the viewer's protocol (foxglove: its WebSocket protocol)")
    p.add_argument("endpoint", metavar="URL", help="the robot's telemetry, e.g. tcp://robot:5556")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free one); default 8765")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--map", metavar="YAML", help="a laser robot's map, when it is not one shipped with legged-mcl")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--every", type=float, default=5.0, help="seconds between summary lines (default 5)")


class FoxgloveBridge:
    """Telemetry in, Foxglove WebSocket out. `port` 0 takes a free one (`self.port`)."""

    def __init__(self, endpoint, host="127.0.0.1", port=8765, map_path=None):
        import foxglove

        from onboard.runtime.telemetry import subscriber
        from tools.foxglove.live import TOPICS, LiveScene

        self._foxglove = foxglove
        self.scene = LiveScene(map_path)
        self.counts = {}
        self.received = self.bad = 0
        self.sub = subscriber(endpoint, (b"", b"thumbnail"), hwm=256)  # the thumbnail is opt-in: not part of ""
        self.context = foxglove.Context()
        # every channel before the server starts: a client then gets them all when it connects (a channel made
        # later is advertised to a connected client before the SDK's server takes subscriptions to it: seen
        # here as "Unknown channel ID" for a subscription sent right after the advertisement)
        self.channels = {topic: self._make_channel(topic, schema) for topic, schema in TOPICS.items()}
        try:
            self.server = foxglove.start_server(name="legged-mcl", host=host, port=port, context=self.context)
        except Exception as e:  # the SDK's own error type for a port in use or a bad address
            self.sub.close(0)
            raise LeggedMclError(f"{host}:{port}: cannot serve: {e}") from None
        self.host, self.port = host, self.server.port

    def _make_channel(self, topic, schema_name):
        from tools.foxglove.live import OWN_SCHEMAS
        from tools.foxglove.schemas import channel_schema

        name, schema = channel_schema(topic, schema_name, OWN_SCHEMAS)
        return self._foxglove.Channel(
            topic, schema=self._foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode()),
            message_encoding="json", context=self.context)

    def handle(self, frames):
        """One telemetry message (its ZMQ frames) to Foxglove; False when it was bad."""
        from onboard.runtime.telemetry import decode
        from tools.foxglove.messages import nanoseconds

        try:
            topic, payload, t = decode(frames)
            if not math.isfinite(t):
                raise ValueError(f"{topic}: time {t}")
            out = self.scene.messages(topic, payload, t)
        except ValueError:
            self.bad += 1
            return False
        self.received += 1
        ns = nanoseconds(t)
        for fox_topic, _, data in out:
            self.channels[fox_topic].log(data, log_time=ns)
            self.counts[fox_topic] = self.counts.get(fox_topic, 0) + 1
        return True

    def poll(self, timeout_ms=100):
        """Handle what arrived within `timeout_ms` (at most 256 messages)."""
        if not self.sub.poll(timeout_ms):
            return
        import zmq

        for _ in range(256):
            try:
                frames = self.sub.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            self.handle(frames)

    def summary(self):
        topics = " ".join(f"{k}={v}" for k, v in sorted(self.counts.items()))
        warn = f"; the robot's map {self.scene.refused_map!r} is not opened from the network: give --map" \
            if self.scene.world is None and self.scene.refused_map else ""
        return f"ws://{self.host}:{self.port}: received {self.received}, bad {self.bad}; sent {topics or 'nothing'}{warn}"

    def close(self):
        self.server.stop()
        self.sub.close(0)


def run(args):
    import importlib.util

    if importlib.util.find_spec("foxglove") is None:
        raise LeggedMclError("bridge foxglove needs the foxglove-sdk package: pip install -e '.[tools]'")
    if not 0 <= args.port <= 65535:
        raise LeggedMclError(f"--port must be in 0..65535, got {args.port}")
    if args.every <= 0 or (args.seconds is not None and args.seconds <= 0):
        raise LeggedMclError("--every and --seconds must be > 0")
    bridge = FoxgloveBridge(args.endpoint, args.host, args.port, args.map)
    print(f"serving {args.endpoint} to Foxglove at ws://{args.host}:{bridge.port} (Ctrl-C to stop)", flush=True)
    start = next_line = time.monotonic()
    try:
        while args.seconds is None or time.monotonic() - start < args.seconds:
            bridge.poll(100)
            if time.monotonic() >= next_line:
                next_line += args.every
                print(bridge.summary(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        bridge.close()
    print(bridge.summary())
    if not bridge.received:
        print(f"no telemetry received from {args.endpoint}", file=sys.stderr)
        return 1
    return 0
