"""`v4l2:///dev/video0?width=208&height=160&buffers=4`: a Linux camera through
V4L2's memory-mapped streaming I/O, in pure Python (fcntl.ioctl, mmap, struct).

The device is asked for YUYV (4:2:2) at the given size; each `poll()`
dequeues the frames that are ready (never waiting: the device is opened
non-blocking), converts the newest to the YCbCr layout vision reads (chroma
repeated over each pixel pair), requeues the buffers and returns one `frame`
record (log format). Frames carry no head angles: the runtime adds the
latest joint readings' `head_pan` / `head_tilt`. Use it as the camera beside
a joint backend: `--hal serial:///dev/ttyUSB0 --camera v4l2:///dev/video0`.

Untested on hardware here (no camera on the development machine): the ioctl
numbers and structure layouts are checked against the kernel's x86-64 ABI in
tests/test_v4l2.py; a 32-bit robot has other `struct v4l2_buffer` sizes.
"""

import errno
import fcntl
import mmap
import os
import struct
import time

import numpy as np

from hal.base import Backend
from onboard.errors import HalError
from onboard.logs.log_format import LOG_VERSION


def _ioc(direction, nr, size):
    """Linux _IOC(dir, 'V', nr, size): dir 1 write, 2 read, 3 both."""
    return (direction << 30) | (size << 16) | (ord("V") << 8) | nr


CAPABILITY = struct.Struct("<16s32s32sIII12x")  # struct v4l2_capability (104 bytes)
FORMAT = struct.Struct("<I4xIIIIIIIIIIII152x")  # struct v4l2_format with its v4l2_pix_format (208)
REQUESTBUFFERS = struct.Struct("<IIIIB3x")  # struct v4l2_requestbuffers (20)
BUFFER = struct.Struct("<IIIII4xqq16sIIQIIi4x")  # struct v4l2_buffer, 64-bit (88)

VIDIOC_QUERYCAP = _ioc(2, 0, CAPABILITY.size)
VIDIOC_S_FMT = _ioc(3, 5, FORMAT.size)
VIDIOC_REQBUFS = _ioc(3, 8, REQUESTBUFFERS.size)
VIDIOC_QUERYBUF = _ioc(3, 9, BUFFER.size)
VIDIOC_QBUF = _ioc(3, 15, BUFFER.size)
VIDIOC_DQBUF = _ioc(3, 17, BUFFER.size)
VIDIOC_STREAMON = _ioc(1, 18, 4)
VIDIOC_STREAMOFF = _ioc(1, 19, 4)

BUF_TYPE_VIDEO_CAPTURE = 1
MEMORY_MMAP = 1
FIELD_NONE = 1
CAP_VIDEO_CAPTURE = 0x1
CAP_STREAMING = 0x04000000
PIX_FMT_YUYV = int.from_bytes(b"YUYV", "little")


def pack_format(width, height):
    return FORMAT.pack(BUF_TYPE_VIDEO_CAPTURE, width, height, PIX_FMT_YUYV, FIELD_NONE, 0, 0, 0, 0, 0, 0, 0, 0)


def pack_buffer(index=0):
    return BUFFER.pack(index, BUF_TYPE_VIDEO_CAPTURE, 0, 0, 0, 0, 0, b"", 0, MEMORY_MMAP, 0, 0, 0, 0)


def unpack_buffer(data):
    """(index, bytesused, offset, length) of a struct v4l2_buffer."""
    f = BUFFER.unpack(data)
    return f[0], f[2], f[10], f[11]


def yuyv_to_ycbcr(data, width, height):
    """YUYV 4:2:2 bytes -> (height, width, 3) uint8 Y Cb Cr, each pair's chroma on both pixels."""
    q = np.frombuffer(data, np.uint8, count=width * height * 2).reshape(height, width // 2, 4)
    out = np.empty((height, width, 3), np.uint8)
    out[:, :, 0] = q[:, :, [0, 2]].reshape(height, width)
    out[:, 0::2, 1] = out[:, 1::2, 1] = q[:, :, 1]
    out[:, 0::2, 2] = out[:, 1::2, 2] = q[:, :, 3]
    return out


class V4L2Backend(Backend):
    def __init__(self, device, width=208, height=160, buffers=4, clock=time.monotonic):
        self.device, self.width, self.height, self.clock = device, width, height, clock
        self.header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": "robot", "field": "paper", "camera": device}
        self.frames = self.dropped = self.errors = 0
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NONBLOCK)
        except OSError as e:
            raise HalError(f"{device}: cannot open: {e.strerror}") from None
        try:
            self._start(buffers)
        except OSError as e:
            os.close(self.fd)
            raise HalError(f"{device}: not a V4L2 capture device ({e.strerror})") from None

    @classmethod
    def from_url(cls, params, **_):
        device = params.device("v4l2:///dev/video0")
        width, height = params.get("width", int, 208), params.get("height", int, 160)
        buffers = params.get("buffers", int, 4)
        if width <= 0 or height <= 0 or width % 2 or not 1 <= buffers <= 32:
            raise HalError(f"{params.url}: width and height must be > 0 (width even), buffers 1..32")
        params.done()
        return cls(device, width, height, buffers)

    def _start(self, n):
        caps = CAPABILITY.unpack(fcntl.ioctl(self.fd, VIDIOC_QUERYCAP, bytes(CAPABILITY.size)))
        device_caps = caps[5] or caps[4]
        if not device_caps & CAP_VIDEO_CAPTURE or not device_caps & CAP_STREAMING:
            raise OSError(errno.ENODEV, "no video capture with streaming I/O")
        fmt = FORMAT.unpack(fcntl.ioctl(self.fd, VIDIOC_S_FMT, pack_format(self.width, self.height)))
        if fmt[3] != PIX_FMT_YUYV:
            raise OSError(errno.EINVAL, "the device does not deliver YUYV")
        self.width, self.height = fmt[1], fmt[2]  # what the driver chose
        req = REQUESTBUFFERS.unpack(fcntl.ioctl(self.fd, VIDIOC_REQBUFS,
                                                REQUESTBUFFERS.pack(n, BUF_TYPE_VIDEO_CAPTURE, MEMORY_MMAP, 0, 0)))
        self.maps = []
        for i in range(req[0]):
            _, _, offset, length = unpack_buffer(fcntl.ioctl(self.fd, VIDIOC_QUERYBUF, pack_buffer(i)))
            self.maps.append(mmap.mmap(self.fd, length, mmap.MAP_SHARED, mmap.PROT_READ, offset=offset))
            fcntl.ioctl(self.fd, VIDIOC_QBUF, pack_buffer(i))
        fcntl.ioctl(self.fd, VIDIOC_STREAMON, struct.pack("<I", BUF_TYPE_VIDEO_CAPTURE))

    def poll(self):
        newest = None
        while True:
            try:
                index, used, _, _ = unpack_buffer(fcntl.ioctl(self.fd, VIDIOC_DQBUF, pack_buffer()))
            except BlockingIOError:
                break
            except OSError:
                self.errors += 1
                break
            if newest is not None:
                self.dropped += 1  # an older frame: the loop only needs the newest
            if used >= self.width * self.height * 2:
                newest = yuyv_to_ycbcr(self.maps[index][:used], self.width, self.height)
            try:
                fcntl.ioctl(self.fd, VIDIOC_QBUF, pack_buffer(index))
            except OSError:
                self.errors += 1
        if newest is None:
            return []
        self.frames += 1
        h, w, _ = newest.shape
        return [{"type": "frame", "t": self.clock(), "width": w, "height": h, "format": "ycbcr",
                 "data": newest.tobytes()}]

    def status(self):
        return {"camera_frames": self.frames, "camera_dropped": self.dropped, "camera_errors": self.errors}

    def close(self):
        if getattr(self, "fd", None) is None:
            return
        try:
            fcntl.ioctl(self.fd, VIDIOC_STREAMOFF, struct.pack("<I", BUF_TYPE_VIDEO_CAPTURE))
        except OSError:
            pass
        for m in getattr(self, "maps", []):
            m.close()
        os.close(self.fd)
        self.fd = None
