"""The joint-controller serial protocol (docs/serial-protocol.md): pure framing, no I/O.

A frame on the wire is COBS(body) + b"\\x00", where
body = type (u8) | sequence (u8) | msgpack payload | CRC-16/CCITT-FALSE (u16, big-endian)
and the CRC covers type, sequence and payload. `encode_frame` builds one;
`FrameReader.feed(bytes)` returns the good messages in a chunk of the stream
and counts every bad frame (bad COBS, bad CRC, undecodable payload, unknown
type, oversize) and every sequence gap; it resynchronises at the next 0x00.
"""

import binascii
from dataclasses import dataclass, fields

import msgpack

from onboard.safe_msgpack import unpack

DELIMITER = b"\x00"
MAX_FRAME = 4096  # bytes of encoded frame; longer runs are discarded up to the next delimiter

# message types: controller -> host
HEARTBEAT = 0x01
JOINT_STATE = 0x02
ODOMETRY = 0x03
OBSERVATIONS = 0x04  # landmark observations from a vision co-processor (the fake controller sends them)
TRUTH = 0x05  # ground truth, simulators only (hardware-in-loop tests)
# host -> controller
WALK_COMMAND = 0x10
HEAD_COMMAND = 0x11

NAMES = {HEARTBEAT: "heartbeat", JOINT_STATE: "joint_state", ODOMETRY: "odometry", OBSERVATIONS: "observations",
         TRUTH: "truth", WALK_COMMAND: "walk_command", HEAD_COMMAND: "head_command"}


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor (check: "123456789" -> 0x29B1)."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result has no zero bytes."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode; raises ValueError on a malformed encoding."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ValueError("zero byte inside a COBS frame")
        end = i + code
        if end > n:
            raise ValueError("COBS block runs past the end of the frame")
        block = data[i + 1:end]
        if 0 in block:
            raise ValueError("zero byte inside a COBS frame")
        out += block
        i = end
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


def encode_frame(msg_type: int, seq: int, payload) -> bytes:
    """One wire frame (delimiter included) carrying `payload` (msgpack-able)."""
    body = bytes((msg_type & 0xFF, seq & 0xFF)) + msgpack.packb(payload, use_bin_type=True)
    return cobs_encode(body + crc16_ccitt_false(body).to_bytes(2, "big")) + DELIMITER


@dataclass
class LinkCounters:
    """What a reader has seen; every bad frame lands in exactly one error counter."""

    frames: int = 0  # good messages delivered
    bad_cobs: int = 0
    bad_crc: int = 0  # includes frames too short to hold type, sequence and CRC
    bad_payload: int = 0  # msgpack that does not decode, or is not a map
    unknown_type: int = 0
    oversize: int = 0
    sequence_gaps: int = 0  # messages missing between two good ones (by sequence number)

    def errors(self) -> int:
        return self.bad_cobs + self.bad_crc + self.bad_payload + self.unknown_type + self.oversize

    def as_dict(self):
        return {f.name: getattr(self, f.name) for f in fields(self)}


class FrameReader:
    """Stream decoder: `feed(chunk)` -> list of (type, seq, payload dict)."""

    def __init__(self, known_types=frozenset(NAMES)):
        self.known = known_types
        self.counters = LinkCounters()
        self._buf = bytearray()
        self._discarding = False  # inside an oversize frame: drop bytes up to the next delimiter
        self._last_seq = None

    def resync(self):
        """Forget a partial frame and the sequence (after a reconnect)."""
        self._buf.clear()
        self._discarding = False
        self._last_seq = None

    def feed(self, chunk: bytes):
        out = []
        start = 0
        while True:
            end = chunk.find(0, start)
            if end < 0:
                self._append(chunk[start:])
                return out
            self._append(chunk[start:end])
            if self._discarding:
                self._discarding = False
            elif self._buf:
                msg = self._decode(bytes(self._buf))
                if msg is not None:
                    out.append(msg)
            self._buf.clear()
            start = end + 1

    def _append(self, data):
        if self._discarding or not data:
            return
        if len(self._buf) + len(data) > MAX_FRAME:
            self.counters.oversize += 1
            self._buf.clear()
            self._discarding = True
            return
        self._buf += data

    def _decode(self, frame):
        c = self.counters
        try:
            body = cobs_decode(frame)
        except ValueError:
            c.bad_cobs += 1
            return None
        if len(body) < 4 or crc16_ccitt_false(body[:-2]) != int.from_bytes(body[-2:], "big"):
            c.bad_crc += 1
            return None
        msg_type, seq = body[0], body[1]
        try:
            payload = unpack(body[2:-2], MAX_FRAME)
        except ValueError:
            c.bad_payload += 1
            return None
        if not isinstance(payload, dict):
            c.bad_payload += 1
            return None
        if msg_type not in self.known:
            c.unknown_type += 1
            return None
        if self._last_seq is not None:
            c.sequence_gaps += (seq - self._last_seq - 1) & 0xFF
        self._last_seq = seq
        c.frames += 1
        return msg_type, seq, payload
