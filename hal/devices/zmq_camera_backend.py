"""`zmq://host:5557?topic=frame`: camera frames from a vendor process over ZMQ.

For robots whose camera is reachable only through another process (the
vendor's middleware): that process publishes each frame on a PUB socket as
two frames [topic, msgpack map], the map a `frame` record of the log format
(`t`, `width`, `height`, `format` "ycbcr", `data` bytes, optionally `pan` and
`tilt`). This backend subscribes (a SUB socket, connect), and each `poll()`
takes everything waiting without blocking and returns the newest good frame;
older ones are counted as dropped, malformed ones as bad.
"""

import zmq

from hal.base import Backend
from onboard.errors import HalError
from onboard.logs.log_format import LOG_VERSION
from onboard.safe_msgpack import unpack
from onboard.vision.detector import FrameError, frame_from_record


MAX_MESSAGE = 2 * 1024 * 1024  # bytes: a 208x160 YCbCr frame is 100 kB; a VGA one 0.9 MB


class ZmqCameraBackend(Backend):
    def __init__(self, endpoint, topic="frame", context=None):
        self.endpoint = endpoint
        self.header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": "robot", "field": "paper", "camera": endpoint}
        self.socket = (context or zmq.Context.instance()).socket(zmq.SUB)
        self.socket.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE)  # a bigger message drops the sender, unread
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.RCVHWM, 4)  # a slow loop keeps only the latest few frames queued
        try:
            self.socket.connect(endpoint)
        except zmq.ZMQError as e:
            self.socket.close(0)
            raise HalError(f"{endpoint}: cannot connect: {e}") from None
        self.socket.setsockopt(zmq.SUBSCRIBE, topic.encode())
        self.frames = self.dropped = self.bad = 0

    @classmethod
    def from_url(cls, params, **_):
        if not params.netloc:
            raise HalError(f"{params.url}: no host:port (zmq://host:5557)")
        topic = params.get("topic", str, "frame")
        params.done()
        return cls(f"tcp://{params.netloc}", topic)

    def poll(self):
        newest = None
        while True:
            try:
                parts = self.socket.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                break
            try:
                rec = unpack(parts[-1], MAX_MESSAGE)
                if not isinstance(rec, dict) or not isinstance(rec.get("t"), (int, float)):
                    raise FrameError("not a frame record")
                frame_from_record(rec)  # validates size and format
            except (FrameError, ValueError, TypeError):
                self.bad += 1
                continue
            if newest is not None:
                self.dropped += 1
            newest = dict(rec, type="frame")
        if newest is None:
            return []
        self.frames += 1
        return [newest]

    def status(self):
        return {"camera_frames": self.frames, "camera_dropped": self.dropped, "camera_bad": self.bad}

    def close(self):
        if not self.socket.closed:
            self.socket.close(0)
