"""`zmq://host:5557?topic=frame&max_bytes=2097152&silence=3[&server_key=PUB.key&key=ME.key_secret]`:
camera frames from a vendor process over ZMQ.

For robots whose camera is reachable only through another process (the
vendor's middleware): that process publishes each frame on a PUB socket as
two frames [topic, msgpack map], the map a `frame` record of the log format
(`t`, `width`, `height`, `format` "ycbcr", `data` bytes, optionally `pan` and
`tilt`). This backend subscribes (a SUB socket, connect); `poll()` never
blocks and returns the newest good frame since the last poll; older ones are
counted as dropped, malformed ones as bad.

The publisher is not trusted (docs/reliability.md). libzmq's SUB limits only
each part of a message (MAXMSGSIZE) and buffers a multipart message whole
before its first part can be read: a 200-part message of 1 MB parts would
cost 200 MB whatever the reader did. So a receiver thread reads the wire
protocol itself (hal/devices/zmtp_subscriber.py, ZMTP 3 with NULL security,
which any libzmq PUB speaks): every frame header is seen before its body, a
part over `max_bytes` (`camera_oversize`) or a third part (`camera_multipart`;
no frame message has one) closes the connection before any of it is read, and
memory is bounded by one part. It connects again after a wait that grows by
`silence` up to 30 s while the publisher keeps failing (`camera_reconnects`),
also when nothing good has come for `silence` s. `camera_silent_s` says for how
long the camera has been silent (the loop reports the silence on telemetry and
the console). With the publisher's CURVE public key (`server_key=PATH`, and
this robot's key pair `key=PATH.key_secret`) the connection is libzmq's, with
CURVE: nothing but that publisher can connect, and it is trusted with its
message sizes.
"""

import threading
import time

import zmq

from hal.base import Backend
from hal.devices.zmtp_subscriber import ProtocolError, ZmtpSubscriber
from onboard.errors import HalError, LogError
from onboard.logs.log_format import LOG_VERSION, validate_record
from onboard.safe_msgpack import unpack
from onboard.vision.detector import FrameError, frame_from_record

MAX_MESSAGE = 2 * 1024 * 1024  # bytes: a 208x160 YCbCr frame is 100 kB; a VGA one 0.9 MB
SILENCE = 3.0  # s without a good frame before the camera is connected afresh
MAX_BACKOFF = 30.0  # s between reconnections while the publisher keeps failing


class ZmqCameraBackend(Backend):
    validated = True  # each frame is checked as it is taken off the socket (_take)

    def __init__(self, endpoint, topic="frame", max_bytes=MAX_MESSAGE, silence=SILENCE, curve=None, context=None):
        """`curve`: None, or (the publisher's public key, this robot's public and secret keys), z85."""
        self.endpoint, self.topic, self.max_bytes, self.silence = endpoint, topic.encode(), max_bytes, silence
        self._curve = curve
        self.header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": "robot", "field": "paper",
                       "camera": endpoint}
        self._ctx = context or zmq.Context.instance()
        host, _, port = endpoint[len("tcp://"):].rpartition(":")
        if not endpoint.startswith("tcp://") or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise HalError(f"{endpoint}: not tcp://host:port")
        self.frames = self.dropped = self.bad = self.multipart = self.oversize = self.reconnects = 0
        self._newest = None  # the newest good frame not yet polled
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._last_good = self._connected_at = time.monotonic()
        self._conn, self._attempted = None, 0  # connected by the receiver thread (it may take a while)
        self._connected_at = -1e9
        self._thread = threading.Thread(target=self._receive, name="zmq-camera", daemon=True)
        self._thread.start()

    @classmethod
    def from_url(cls, params, **_):
        if not params.netloc:
            raise HalError(f"{params.url}: no host:port (zmq://host:5557)")
        topic = params.get("topic", str, "frame")
        max_bytes = params.get("max_bytes", int, MAX_MESSAGE)
        silence = params.get("silence", float, SILENCE)
        server_key, key = params.get("server_key"), params.get("key")
        params.done()
        if max_bytes < 1024 or not silence > 0:
            raise HalError(f"{params.url}: max_bytes must be >= 1024 and silence > 0")
        curve = None
        if server_key or key:
            from onboard.errors import ConfigError
            from onboard.runtime.keys import load_server_keys, public_key

            if not (server_key and key):
                raise HalError(f"{params.url}: CURVE needs both server_key (the publisher's .key) and key "
                               "(this robot's .key_secret)")
            try:
                curve = (public_key(server_key), *load_server_keys(key))
            except ConfigError as e:
                raise HalError(f"{params.url}: {e}") from None
        return cls(f"tcp://{params.netloc}", topic, max_bytes, silence, curve)

    def _connect(self):
        """A connection with `receive()` (one message's parts, or None) and `close()`."""
        if self._curve is not None:
            return _LibzmqSubscriber(self._ctx, self.endpoint, self.topic, self.max_bytes, self._curve)
        host, port = self.endpoint[len("tcp://"):].rsplit(":", 1)
        return ZmtpSubscriber(host.strip("[]"), int(port), self.topic, self.max_bytes)

    # -- the receiver thread ----------------------------------------------------------
    def _receive(self):
        wait = self.silence
        while not self._stop.is_set():
            if self._conn is None:  # not connected, or dropped after an offence: again once the wait is over
                if time.monotonic() < self._connected_at + wait:
                    self._stop.wait(0.05)
                    continue
                self._connected_at = time.monotonic()
                self.reconnects += self._attempted  # every attempt after the first
                self._attempted = 1
                try:
                    self._conn = self._connect()
                except (OSError, ProtocolError, zmq.ZMQError):
                    wait = min(wait + self.silence, MAX_BACKOFF)  # nobody there, or not a ZMTP publisher
                    continue
            try:
                message = self._conn.receive()
            except (OSError, ProtocolError, zmq.ZMQError) as e:  # a broken limit or connection: dropped, unread
                if "parts" in str(e):
                    self.multipart += 1
                elif "byte part" in str(e):
                    self.oversize += 1
                self._drop(wait)
                wait = min(wait + self.silence, MAX_BACKOFF)
                continue
            if message is None:
                if time.monotonic() - max(self._last_good, self._connected_at) > wait:
                    self._drop(wait)  # silent: connect afresh
                    wait = min(wait + self.silence, MAX_BACKOFF)
                continue
            if self._take(message[-1]):
                wait = self.silence

    def _drop(self, wait):
        self._conn.close()
        self._conn = None
        self._connected_at = time.monotonic()

    def _take(self, payload):
        try:
            rec = unpack(payload, self.max_bytes)
            if not isinstance(rec, dict):
                raise FrameError("not a frame record")
            rec = dict(rec, type="frame")
            validate_record(rec, 1)  # every field in range (pan, tilt, sizes...)
            frame_from_record(rec)  # size and format
        except (FrameError, LogError, ValueError, TypeError):
            self.bad += 1
            return False
        with self._lock:
            if self._newest is not None:
                self.dropped += 1
            self._newest = rec
        self._last_good = time.monotonic()
        return True

    # -- the loop's side --------------------------------------------------------------
    def poll(self):
        with self._lock:
            newest, self._newest = self._newest, None
        if newest is None:
            return []
        self.frames += 1
        return [newest]

    def status(self):
        return {"camera_frames": self.frames, "camera_dropped": self.dropped, "camera_bad": self.bad,
                "camera_multipart": self.multipart, "camera_oversize": self.oversize,
                "camera_reconnects": self.reconnects,
                "camera_silent_s": round(time.monotonic() - self._last_good, 2)}

    def close(self):
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join()
            if self._conn is not None:
                self._conn.close()


class _LibzmqSubscriber:
    """libzmq's SUB (for CURVE, which the plain reader does not speak), behind the same
    `receive()`: the publisher is then authenticated, and trusted with its message sizes."""

    def __init__(self, ctx, endpoint, topic, max_bytes, curve):
        s = ctx.socket(zmq.SUB)
        s.setsockopt(zmq.MAXMSGSIZE, max_bytes)
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.RCVHWM, 4)
        s.curve_serverkey, s.curve_publickey, s.curve_secretkey = curve
        s.connect(endpoint)
        s.setsockopt(zmq.SUBSCRIBE, topic)
        self.socket = s

    def receive(self):
        if not self.socket.poll(50):
            return None
        parts = self.socket.recv_multipart(zmq.NOBLOCK)
        if len(parts) > 2:
            raise ProtocolError(f"a message of {len(parts)} parts")
        return parts

    def close(self):
        self.socket.close(0)

