"""`zmq://host:5557?topic=frame&max_bytes=2097152&silence=3[&server_key=PUB.key&key=ME.key_secret]`:
camera frames from a vendor process over ZMQ.

For robots whose camera is reachable only through another process (the
vendor's middleware): that process publishes each frame on a PUB socket as
two frames [topic, msgpack map], the map a `frame` record of the log format
(`t`, `width`, `height`, `format` "ycbcr", `data` bytes, optionally `pan` and
`tilt`). This backend subscribes (a SUB socket, connect); `poll()` never
blocks and returns the newest good frame since the last poll; older ones are
counted as dropped, malformed ones as bad.

The publisher is not trusted (docs/reliability.md). libzmq limits only each
part of a message (MAXMSGSIZE) and buffers a multipart message whole before
the first part can be read, so a 200-part message of 1 MB parts costs 200 MB
for a moment, whatever the reader does. What this backend does: a receiver
thread closes the socket at a message's third part (`camera_multipart`; no
frame message has one), which frees it, returns the memory to the system, and
waits before connecting again, so a hostile publisher costs one burst per
wait, not a growing heap. To exclude strangers altogether, give the
publisher's CURVE public key (`server_key=PATH`, with this robot's key pair
`key=PATH.key_secret`): then nothing but that publisher can even connect.
A part over `max_bytes` makes libzmq drop the
connection without reconnecting; so when nothing good has arrived for
`silence` s, the socket is closed and connected afresh (`camera_reconnects`,
after a wait growing by `silence` up to 30 s while the publisher keeps failing), and
`camera_silent_s` says for how long the camera has been silent (the loop
reports the silence on telemetry and the console).
"""

import ctypes
import threading
import time

import zmq

from hal.base import Backend
from onboard.errors import HalError, LogError
from onboard.logs.log_format import LOG_VERSION, validate_record
from onboard.safe_msgpack import unpack
from onboard.vision.detector import FrameError, frame_from_record

MAX_MESSAGE = 2 * 1024 * 1024  # bytes: a 208x160 YCbCr frame is 100 kB; a VGA one 0.9 MB
SILENCE = 3.0  # s without a good frame before the socket is connected afresh
MAX_BACKOFF = 30.0  # s between reconnections while the publisher keeps failing
TRIM_AFTER = (0.05, 0.5, 2.0, 5.0)  # s after closing a socket at which freed memory is returned


class ZmqCameraBackend(Backend):
    def __init__(self, endpoint, topic="frame", max_bytes=MAX_MESSAGE, silence=SILENCE, curve=None, context=None):
        """`curve`: None, or (the publisher's public key, this robot's public and secret keys), z85."""
        self.endpoint, self.topic, self.max_bytes, self.silence = endpoint, topic.encode(), max_bytes, silence
        self._curve = curve
        self.header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": "robot", "field": "paper",
                       "camera": endpoint}
        self._ctx = context or zmq.Context.instance()
        self.frames = self.dropped = self.bad = self.multipart = self.reconnects = 0
        self._newest = None  # the newest good frame not yet polled
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._last_good = self._connected_at = time.monotonic()
        self._trims = []  # when to hand freed memory back to the system after an offence
        self._socket = self._connect()  # a bad endpoint fails here, in the caller's thread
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
        s = self._ctx.socket(zmq.SUB)
        s.setsockopt(zmq.MAXMSGSIZE, self.max_bytes)  # a bigger part drops the sender, unread
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.RCVHWM, 4)
        if self._curve is not None:
            s.curve_serverkey, s.curve_publickey, s.curve_secretkey = self._curve
        try:
            s.connect(self.endpoint)
        except zmq.ZMQError as e:
            s.close(0)
            raise HalError(f"{self.endpoint}: cannot connect: {e}") from None
        s.setsockopt(zmq.SUBSCRIBE, self.topic)
        return s

    # -- the receiver thread ----------------------------------------------------------
    def _receive(self):
        wait, parts = self.silence, []
        while not self._stop.is_set():
            if self._trims and time.monotonic() >= self._trims[0]:
                self._trims.pop(0)
                _trim_memory()
            if self._socket is None:  # closed after an offence: reconnect once the wait is over
                if time.monotonic() >= self._connected_at + wait:
                    self._reconnect()
                else:
                    self._stop.wait(0.05)
                continue
            if not self._socket.poll(50):
                if time.monotonic() - max(self._last_good, self._connected_at) > wait:
                    self._reconnect()  # silent: libzmq may have dropped an oversize sender for good
                    parts, wait = [], min(wait + self.silence, MAX_BACKOFF)
                continue
            try:
                part = self._socket.recv(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                continue
            parts.append(part)
            if part.more:
                if len(parts) >= 2:  # a third part: no frame message has one
                    self.multipart += 1
                    parts, wait = [], min(wait + self.silence, MAX_BACKOFF)
                    self._drop_socket()
                continue
            message, parts = parts, []
            if self._take(message[-1].bytes):
                wait = self.silence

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

    def _drop_socket(self):
        """Close the socket (libzmq frees what it buffered of the offending message) and
        hand the memory back to the system; the loop above reconnects after the wait."""
        self._socket.close(0)
        self._socket = None
        self._connected_at = now = time.monotonic()
        self._trims = [now + d for d in TRIM_AFTER]  # libzmq's reaper frees the pipe in its own time

    def _reconnect(self):
        if self._socket is not None:
            self._socket.close(0)
        self._socket = self._connect()
        self.reconnects += 1
        self._connected_at = time.monotonic()  # the wait before the next attempt restarts with this one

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
                "camera_multipart": self.multipart, "camera_reconnects": self.reconnects,
                "camera_silent_s": round(time.monotonic() - self._last_good, 2)}

    def close(self):
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join()
            if self._socket is not None:
                self._socket.close(0)


def _trim_memory():
    """glibc keeps freed heap memory for reuse; a multipart burst's would stay resident."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the memory is reused, not returned
        pass
