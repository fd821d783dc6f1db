"""Attacks from outside the robot's process, for the soak and the adversarial
tests (tests/test_attacks.py): each runs in its own process, so the memory it
spends is not counted as the runtime's.

    python tools/commands/attacks.py KIND ENDPOINT SECONDS [RATE]   (it imports only zmq, msgpack, numpy)

KIND:
  stalled-subscriber   a telemetry subscriber that connects and never reads
  subscription-flood   distinct subscriptions as fast as ZMQ takes them: 40-byte
                       ones for half the time, then 100 kB ones (the trie-growing attack)
  connection-flood     200 idle TCP connections that never speak ZMTP, and 40
                       ZMQ subscribers that do, held open
  camera-oversize      a PUB bound at ENDPOINT sending 1280x720 frames (2.8 MB,
                       over the camera's message limit) for a third of the time,
                       then good 208x160 ones
  camera-multipart     the same with 200-part messages of 1 MB parts
"""

import socket
import sys
import time
from urllib.parse import urlsplit

import msgpack
import numpy as np
import zmq

KINDS = ("stalled-subscriber", "subscription-flood", "connection-flood", "camera-oversize", "camera-multipart")


def stalled_subscriber(endpoint, seconds):
    s = zmq.Context.instance().socket(zmq.SUB)
    s.setsockopt(zmq.RCVHWM, 1)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    s.setsockopt(zmq.SUBSCRIBE, b"")
    time.sleep(seconds)  # connected, never read
    s.close(0)


def subscription_flood(endpoint, seconds):
    s = zmq.Context.instance().socket(zmq.XSUB)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.SNDHWM, 1000)
    s.connect(endpoint)
    start, k = time.monotonic(), 0
    while (now := time.monotonic() - start) < seconds:
        k += 1
        size = 40 if now < seconds / 2 else 100_000  # many small distinct ones, then big ones
        try:
            s.send(b"\x01" + ((b"%d-" % k) * size)[:size], zmq.NOBLOCK)
        except zmq.Again:
            time.sleep(0.001)
    s.close(0)


def connection_flood(endpoint, seconds):
    source, host, port = _addresses(endpoint)
    idle = []
    for _ in range(200):
        try:
            idle.append(socket.create_connection((host, port), timeout=1.0,
                                                 source_address=(source, 0) if source else None))
        except OSError:
            break
    ctx = zmq.Context.instance()
    subs = []
    for _ in range(40):
        s = ctx.socket(zmq.SUB)
        s.setsockopt(zmq.LINGER, 0)
        s.connect(endpoint)
        s.setsockopt(zmq.SUBSCRIBE, b"")
        subs.append(s)
    time.sleep(seconds)
    for s in subs:
        s.close(0)
    for c in idle:
        c.close()


def _addresses(endpoint):
    """(source host or None, host, port) of tcp://HOST:PORT or ZMQ's tcp://SOURCE:0;HOST:PORT."""
    source = None
    if ";" in endpoint:
        first, rest = endpoint.split(";", 1)
        source, endpoint = urlsplit(first).hostname, "tcp://" + rest
    parts = urlsplit(endpoint)
    return source, parts.hostname, parts.port


def good_frame(t):
    """A 208x160 camera frame message for the zmq:// camera backend ([topic, msgpack frame record])."""
    data = np.full((160, 208, 3), 90, np.uint8).tobytes()
    return [b"frame", msgpack.packb({"t": t, "width": 208, "height": 160, "format": "ycbcr", "data": data})]


def camera(endpoint, seconds, kind, rate=30.0):
    """Bad messages for the first third of `seconds`, good frames at `rate` Hz for the rest."""
    s = zmq.Context.instance().socket(zmq.PUB)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.SNDHWM, 8)
    s.bind(endpoint)
    start = time.monotonic()
    big = msgpack.packb({"t": 0.0, "width": 1280, "height": 720, "format": "ycbcr", "data": bytes(1280 * 720 * 3)})
    part = bytes(1024 * 1024)
    while (now := time.monotonic() - start) < seconds:
        if now < seconds / 3:
            message = [b"frame", big] if kind == "camera-oversize" else [b"frame"] + [part] * 200
        else:
            message = good_frame(now)
        try:
            s.send_multipart(message, zmq.NOBLOCK)
        except zmq.Again:
            pass
        time.sleep(1 / 30 if now < seconds / 3 else 1 / rate)
    s.close(0)


def main(argv):
    kind, endpoint, seconds = argv[0], argv[1], float(argv[2])
    rate = float(argv[3]) if len(argv) > 3 else 30.0
    if kind == "stalled-subscriber":
        stalled_subscriber(endpoint, seconds)
    elif kind == "subscription-flood":
        subscription_flood(endpoint, seconds)
    elif kind == "connection-flood":
        connection_flood(endpoint, seconds)
    elif kind in ("camera-oversize", "camera-multipart"):
        camera(endpoint, seconds, kind, rate)
    else:
        raise SystemExit(f"unknown attack {kind!r} (known: {', '.join(KINDS)})")


def launch(kind, endpoint, seconds, rate=30.0):
    """The attack in a new process (subprocess.Popen); wait() for it. `rate`: the good
    camera frames' (Hz)."""
    import subprocess

    return subprocess.Popen([sys.executable, __file__, kind, endpoint, str(seconds), str(rate)])


if __name__ == "__main__":
    main(sys.argv[1:])
