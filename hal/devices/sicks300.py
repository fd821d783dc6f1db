"""SICK S300 continuous data output (RS-422): the telegram parser, pure framing.

Telegram layout, as the scanner sends it (bytes):
  0-3    00 00 00 00        header
  4-5    block number       (00 00)
  6-7    size               16-bit words, big-endian
  8      FF                 coordination flag
  9      device address
  10-11  protocol version   01 02 or 01 03
  12-13  status
  14-17  scan number        big-endian
  18-19  telegram number    big-endian
  20-21  BB BB              distance data block
  22-... 541 words, little-endian, -135 .. +135 deg in 0.5 deg steps:
         bits 0-12 the distance in cm, bit 13 the reflector flag
  last 2 CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection) over
         bytes 4 .. end-2, stored low byte first
The two protocol versions count the size field differently (from byte 4,
or from byte 8, CRC included); both are tried and the CRC decides.
`S300Reader.feed(chunk)` returns the complete, CRC-checked scans in a chunk
of the byte stream; garbage is skipped up to the next header and counted.
"""

from dataclasses import dataclass, fields

import numpy as np

from hal.devices.serial_protocol import crc16_ccitt_false

HEADER = b"\x00\x00\x00\x00"
DISTANCE_BLOCK = b"\xbb\xbb"
BEAMS = 541
ANGLES = np.radians(np.linspace(-135.0, 135.0, BEAMS))  # rad, scanner frame, CCW
DATA_OFFSET = 22
TELEGRAM_BYTES = DATA_OFFSET + 2 * BEAMS + 2  # 1106
MAX_RANGE_CM = (1 << 13) - 1


@dataclass
class S300Counters:
    scans: int = 0
    crc_failures: int = 0
    bad_telegrams: int = 0  # a header that leads nowhere: wrong flag, block, size
    skipped_bytes: int = 0  # garbage between telegrams

    def as_dict(self):
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class S300Scan:
    scan_number: int
    telegram_number: int
    address: int
    ranges: np.ndarray  # (541,) m; 0 where the scanner measured nothing
    reflector: np.ndarray  # (541,) bool


def size_candidates(size_words):
    """Total telegram lengths (bytes) a size field may mean (the two versions' conventions)."""
    return (4 + 2 * size_words, 8 + 2 * size_words)


def parse_telegram(data):
    """An S300Scan from one complete telegram (CRC already checked)."""
    words = np.frombuffer(data, "<u2", count=BEAMS, offset=DATA_OFFSET)
    return S300Scan(int.from_bytes(data[14:18], "big"), int.from_bytes(data[18:20], "big"), data[9],
                    (words & 0x1FFF).astype(float) / 100.0, (words & 0x2000) != 0)


def build_telegram(ranges_m, reflector, scan_number=0, telegram_number=0, address=7, version=(1, 3), size_from=4):
    """A telegram as the scanner would send it (for tests and the simulated scanner)."""
    cm = np.clip(np.rint(np.asarray(ranges_m) * 100), 0, MAX_RANGE_CM).astype(np.uint16)
    words = cm | (np.asarray(reflector, bool).astype(np.uint16) << 13)
    body = bytearray(HEADER + b"\x00\x00" + b"\x00\x00" + bytes([0xFF, address, *version]) + b"\x00\x00")
    body += scan_number.to_bytes(4, "big") + telegram_number.to_bytes(2, "big") + DISTANCE_BLOCK
    body += words.astype("<u2").tobytes()
    total = len(body) + 2
    body[6:8] = ((total - size_from) // 2).to_bytes(2, "big")
    crc = crc16_ccitt_false(bytes(body[4:]))
    return bytes(body) + crc.to_bytes(2, "little")


class S300Reader:
    """Stream decoder: `feed(chunk)` -> list of S300Scan; counts what it throws away."""

    def __init__(self):
        self.buf = bytearray()
        self.counters = S300Counters()

    def feed(self, chunk):
        self.buf += chunk
        out = []
        while True:
            start = self.buf.find(HEADER)
            if start < 0:
                keep = min(len(self.buf), 3)  # a header may straddle chunks
                self.counters.skipped_bytes += len(self.buf) - keep
                del self.buf[:len(self.buf) - keep]
                return out
            if start:
                self.counters.skipped_bytes += start
                del self.buf[:start]
            if len(self.buf) < DATA_OFFSET:
                return out
            b = self.buf
            if b[8] != 0xFF or b[20:22] != DISTANCE_BLOCK:
                self.counters.bad_telegrams += 1
                del self.buf[:1]  # not a telegram start after all: look for the next header
                continue
            size = int.from_bytes(b[6:8], "big")
            lengths = [n for n in size_candidates(size) if n == TELEGRAM_BYTES]
            if not lengths:
                self.counters.bad_telegrams += 1
                del self.buf[:1]
                continue
            n = lengths[0]
            if len(b) < n:
                return out  # wait for the rest
            telegram = bytes(b[:n])
            if crc16_ccitt_false(telegram[4:-2]) != int.from_bytes(telegram[-2:], "little"):
                self.counters.crc_failures += 1
                del self.buf[:1]
                continue
            out.append(parse_telegram(telegram))
            self.counters.scans += 1
            del self.buf[:n]
