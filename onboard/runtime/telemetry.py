"""Telemetry over a ZMQ PUB socket (schema: docs/telemetry.md).

Each message is three frames: [topic, msgpack payload, timestamp], the
timestamp ASCII seconds ("12.345678"): the framing PlotJuggler's ZMQ
subscriber reads, so payloads are maps of numbers and lists of numbers.
Sending never waits: a small send high-water mark, non-blocking sends, and a
message that cannot be queued is dropped and counted. No subscriber, a slow
one or a vanished one therefore cannot delay the loop. Linger 0: closing
never waits for unsent messages.
"""

import msgpack
import numpy as np
import zmq

from onboard.errors import ConfigError
from onboard.safe_msgpack import unpack

SCHEMA_VERSION = 1
TOPICS = ("pose", "particles", "observations", "stats", "static", "truth")  # and "thumbnail" when vision runs; truth when known; "error" once per bug


class Telemetry:
    def __init__(self, endpoint, hwm=16, context=None):
        self._ctx = context or zmq.Context.instance()
        self.socket = self._ctx.socket(zmq.PUB)
        self.socket.setsockopt(zmq.SNDHWM, hwm)
        self.socket.setsockopt(zmq.LINGER, 0)
        try:
            self.socket.bind(endpoint)
        except zmq.ZMQError as e:
            self.socket.close(0)
            raise ConfigError(f"telemetry {endpoint}: cannot bind: {e}") from None
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)  # the real port when bound to '*'
        self.sent = 0
        self.dropped = 0
        self._packer = msgpack.Packer(use_bin_type=True)

    def publish(self, topic, payload, t):
        """Send one message; never blocks. Returns False when it was dropped."""
        payload = dict(payload, schema=SCHEMA_VERSION)
        try:
            self.socket.send_multipart([topic.encode(), self._packer.pack(payload), f"{t:.6f}".encode()],
                                       flags=zmq.NOBLOCK, copy=True)
        except zmq.ZMQError:  # zmq.Again (the queue is full) among them
            self.dropped += 1
            return False
        self.sent += 1
        return True

    def close(self):
        if not self.socket.closed:
            self.socket.close(0)


# -- payloads: plain maps of numbers (see docs/telemetry.md) ---------------------

def pose_payload(estimate, cycle):
    e = estimate
    return {"x": float(e.x), "y": float(e.y), "theta": float(e.theta), "confidence": float(e.confidence),
            "sigma_x": float(np.sqrt(max(e.cov[0, 0], 0.0))), "sigma_y": float(np.sqrt(max(e.cov[1, 1], 0.0))),
            "sigma_theta": float(np.sqrt(max(e.cov[2, 2], 0.0))), "cov_xy": float(e.cov[0, 1]), "cycle": cycle}


def particles_payload(pose, p, count):
    """An evenly strided subsample of `count` particles (x, y, theta, p lists)."""
    n = pose.shape[1]
    idx = np.linspace(0, n - 1, min(count, n)).astype(int)
    return {"x": np.round(pose[0, idx], 4).tolist(), "y": np.round(pose[1, idx], 4).tolist(),
            "theta": np.round(pose[2, idx], 4).tolist(), "p": np.round(p[idx], 4).tolist(), "n": n}


def as_number(v, default=float("nan")):
    """v as a float when it is a number (not a bool), else `default`."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else default


def observations_payload(observations, field_index):
    """One camera frame's observations; landmark ids become their field index
    (numbers plot, strings do not), distance NaN when unknown. Observations of
    unknown landmarks or without a numeric bearing (bad sensor data) are left out."""
    out = {"landmark": [], "bearing": [], "distance": [], "confidence": []}
    for o in observations:
        if not isinstance(o, dict):
            continue
        lid = o.get("landmark")
        i = field_index.get(lid) if isinstance(lid, (str, int)) and not isinstance(lid, bool) else None
        bearing = as_number(o.get("bearing"))
        if i is None or bearing != bearing:
            continue
        out["landmark"].append(i)
        out["bearing"].append(bearing)
        out["distance"].append(as_number(o.get("distance")))
        out["confidence"].append(as_number(o.get("confidence"), 1.0))
    out["count"] = len(out["landmark"])
    return out


def thumbnail_payload(classes, names):
    """A (downsampled) segmented frame: `classes` a flat list of class indices row
    by row, `width`, `height`, `names` the class names by index."""
    return {"width": int(classes.shape[1]), "height": int(classes.shape[0]), "classes": classes.ravel().tolist(),
            "names": list(names)}


# the subscriber's side (legged-mcl listen, view): one message back into (topic, payload, t)
MAX_MESSAGE = 4 * 1024 * 1024  # bytes per telemetry message: the largest (static, thumbnail) are a few kB


def decode(frames):
    """(topic, payload, t) of one message; raises ValueError when it does not follow the schema."""
    if len(frames) != 3:
        raise ValueError(f"expected 3 frames, got {len(frames)}")
    topic = frames[0].decode("ascii", "replace")
    try:
        payload = unpack(frames[1], MAX_MESSAGE)
        t = float(frames[2].decode("ascii"))
    except Exception as e:  # any undecodable message is one bad message, counted by the caller
        raise ValueError(f"undecodable {topic} message: {type(e).__name__}") from None
    if not isinstance(payload, dict):
        raise ValueError(f"{topic} payload is not a map")
    return topic, payload, t
