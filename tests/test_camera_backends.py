"""Camera backends: V4L2's ABI (no camera here: layouts and conversions only),
frames over ZMQ from a vendor process, and a camera beside a joint backend."""

import time

import msgpack
import numpy as np
import pytest
import zmq

from conftest import driver_of
from hal.devices import v4l2_backend as v4l2
from hal.combined import CombinedBackend
from hal.registry import open_backend
from hal.sim.render import Renderer
from onboard.errors import HalError
from onboard.vision.detector import frame_record


def test_v4l2_ioctl_numbers_and_layouts_match_the_kernel_abi():
    # the x86-64 values of linux/videodev2.h (printed by a C program against the kernel headers)
    assert (v4l2.CAPABILITY.size, v4l2.FORMAT.size, v4l2.REQUESTBUFFERS.size, v4l2.BUFFER.size) == (104, 208, 20, 88)
    assert v4l2.VIDIOC_QUERYCAP == 0x80685600
    assert v4l2.VIDIOC_S_FMT == 0xC0D05605
    assert v4l2.VIDIOC_REQBUFS == 0xC0145608
    assert v4l2.VIDIOC_QUERYBUF == 0xC0585609
    assert v4l2.VIDIOC_QBUF == 0xC058560F
    assert v4l2.VIDIOC_DQBUF == 0xC0585611
    assert (v4l2.VIDIOC_STREAMON, v4l2.VIDIOC_STREAMOFF) == (0x40045612, 0x40045613)
    assert v4l2.PIX_FMT_YUYV == 0x56595559
    fmt = v4l2.pack_format(208, 160)
    assert fmt[:4] == (1).to_bytes(4, "little") and fmt[8:20] == b"\xd0\x00\x00\x00\xa0\x00\x00\x00YUYV"
    buf = bytearray(v4l2.pack_buffer(3))
    buf[8:12] = (66560).to_bytes(4, "little")  # bytesused
    buf[64:68] = (4096).to_bytes(4, "little")  # m.offset
    buf[72:76] = (66560).to_bytes(4, "little")  # length
    assert v4l2.unpack_buffer(bytes(buf)) == (3, 66560, 4096, 66560)


def test_yuyv_conversion():
    yuyv = bytes([10, 100, 20, 200, 30, 110, 40, 210])  # two pixel pairs in one row
    out = v4l2.yuyv_to_ycbcr(yuyv, 4, 1)
    assert out.tolist() == [[[10, 100, 200], [20, 100, 200], [30, 110, 210], [40, 110, 210]]]


@pytest.mark.parametrize("url, message", [
    ("v4l2://", "no device"),
    ("v4l2:///dev/no-such-video", "cannot open"),
    ("v4l2:///dev/null", "not a V4L2 capture device"),
    ("v4l2:///dev/video0?width=207", "width even"),
    ("zmq://", "no host:port"),
])
def test_camera_urls_fail_in_one_line(url, message):
    with pytest.raises(HalError) as e:
        open_backend(url)
    assert message in str(e.value) and "\n" not in str(e.value)


def _publisher():
    pub = zmq.Context.instance().socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    return pub, port


def test_frames_from_a_vendor_process_over_zmq(field):
    pub, port = _publisher()
    cam = open_backend(f"zmq://127.0.0.1:{port}")
    time.sleep(0.3)  # the subscription reaches the publisher
    frame = Renderer(field).frame((0.0, 0.0, 0.0), 0.0, 0.0, np.random.default_rng(1))
    for k in range(3):
        rec = frame_record(0.1 * (k + 1), frame, 0.0, 0.0)
        del rec["type"]
        pub.send_multipart([b"frame", msgpack.packb(rec)])
    pub.send_multipart([b"frame", b"\x81\xa1t\xc0"])  # a map with a nil time: bad
    pub.send_multipart([b"frame", msgpack.packb({"t": 1.0, "width": 208, "height": 160, "data": b"short"})])
    deadline, got = time.monotonic() + 5, []
    while not got and time.monotonic() < deadline:
        time.sleep(0.05)
        got = cam.poll()
    time.sleep(0.2)
    assert cam.poll() == []  # anything still in flight was bad
    cam.close()
    pub.close(0)
    assert len(got) == 1 and got[0]["type"] == "frame" and got[0]["t"] == pytest.approx(0.3)
    st = cam.status()
    assert st["camera_dropped"] == 2 and st["camera_bad"] == 2


def test_a_camera_beside_the_joint_backend(field):
    """Frames from the camera backend, head angles from the joints: the loop sees them together."""
    from onboard.behaviour.behaviour import BehaviourConfig
    from onboard.landmarks.config import FilterConfig
    from onboard.runtime.config import RuntimeConfig
    from onboard.landmarks.localizer import Localizer
    from onboard.runtime.loop import Runtime

    class FrameOnly(CombinedBackend.__mro__[1]):  # a camera without head angles, like V4L2
        def __init__(self):
            self.renderer, self.k = Renderer(field), 0

        def poll(self):
            self.k += 1
            rec = frame_record(self.k / 30, self.renderer.frame((0.0, 0.0, 0.0), 0.4, 0.0), 0.0, 0.0)
            del rec["pan"], rec["tilt"]
            return [rec]

    joints = open_backend("sim://?seed=1", field=field)
    joints.head(0.4)
    both = CombinedBackend(joints, FrameOnly())
    rt = Runtime(both, driver_of(Localizer(field, FilterConfig())), RuntimeConfig(telemetry=""), BehaviourConfig())
    for _ in range(30):
        rt.cycle()
    assert rt.driver.frames >= 30 and rt.driver.bad_records == 0
    assert rt.driver.head_angles[0] == pytest.approx(joints.sim.pan, abs=1e-5)  # from the joints records
