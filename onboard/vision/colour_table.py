"""Colour segmentation, CMVision style: per-channel lookups combined into class bits.

A colour table holds, for each of Y, Cb and Cr, a 256-entry array of class
bitmasks: bit k is set where the channel value is inside class k's range.
A pixel belongs to the classes whose bit survives the AND of its three
lookups; the lowest such class wins (classes are listed most specific
first). Class 0 is `unknown`. Three fancy-index lookups and two ANDs per
frame, no Python loop over pixels.

File format (`.msgpack`): a map {"version": 1, "classes": [names, index 1..],
"y", "cb", "cr": 256-entry integer arrays of bitmasks}.
"""

import msgpack
import numpy as np

from onboard.errors import ConfigError
from onboard.safe_files import read_regular
from onboard.safe_msgpack import unpack

TABLE_VERSION = 1
MAX_TABLE_BYTES = 64 * 1024 * 1024  # a 64^3 table of uint16 is 0.5 MB; refuse anything absurd
MAX_CLASSES = 15  # bitmasks in uint16, one bit per class


class ColourTable:
    def __init__(self, classes, y, cb, cr):
        self.classes = ["unknown", *classes]
        if len(classes) > MAX_CLASSES:
            raise ConfigError(f"a colour table holds at most {MAX_CLASSES} classes, got {len(classes)}")
        self.luts = [np.asarray(t, dtype=np.uint16) for t in (y, cb, cr)]
        # bits -> class index: the lowest set bit, 0 when none
        bits = np.arange(1 << len(classes))
        first = np.zeros(bits.size, np.uint8)
        for k in range(len(classes) - 1, -1, -1):
            first[(bits >> k) & 1 == 1] = k + 1
        self._first = first

    @classmethod
    def from_ranges(cls, ranges):
        """{name: ((ymin, ymax), (cbmin, cbmax), (crmin, crmax))}, inclusive, in priority order."""
        names = list(ranges)
        luts = [np.zeros(256, np.uint16) for _ in range(3)]
        v = np.arange(256)
        for k, name in enumerate(names):
            for ch, (lo, hi) in enumerate(ranges[name]):
                luts[ch][(v >= lo) & (v <= hi)] |= np.uint16(1 << k)
        return cls(names, *luts)

    def index(self, name) -> int:
        return self.classes.index(name)

    def segment(self, frame):
        """(H, W, 3) uint8 YCbCr -> (H, W) uint8 class indices (0 unknown)."""
        y, cb, cr = self.luts
        bits = y[frame[..., 0]] & cb[frame[..., 1]] & cr[frame[..., 2]]
        return self._first[bits]

    def to_bytes(self) -> bytes:
        return msgpack.packb({"version": TABLE_VERSION, "classes": self.classes[1:],
                              **{k: t.tolist() for k, t in zip(("y", "cb", "cr"), self.luts)}})

    def save(self, path):
        with open(path, "wb") as f:
            f.write(self.to_bytes())


def load_colour_table(path) -> ColourTable:
    """Read a colour table file; one-line ConfigError when it is not one."""
    try:
        data = read_regular(path, MAX_TABLE_BYTES)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    return colour_table_from_bytes(data, str(path))


def colour_table_from_bytes(raw: bytes, where: str) -> ColourTable:
    """A colour table from a file's bytes (a file, or a log header's inline copy);
    one-line ConfigError naming `where` when it is not one."""
    try:
        data = unpack(raw, MAX_TABLE_BYTES)
    except ValueError as e:
        raise ConfigError(f"{where}: not a colour table ({e})") from None
    path = where
    if not isinstance(data, dict) or data.get("version") != TABLE_VERSION:
        raise ConfigError(f"{path}: not a version-{TABLE_VERSION} colour table")
    classes = data.get("classes")
    if not isinstance(classes, list) or not all(isinstance(c, str) and c for c in classes):
        raise ConfigError(f"{path}: 'classes' must be a list of names")
    luts = []
    for key in ("y", "cb", "cr"):
        t = data.get(key)
        if not isinstance(t, list) or len(t) != 256 or not all(isinstance(v, int) and 0 <= v < 1 << 16 for v in t):
            raise ConfigError(f"{path}: '{key}' must be 256 bitmasks (integers 0..65535)")
        luts.append(t)
    return ColourTable(classes, *luts)
