"""Colour segmentation: each pixel's (Y, Cb, Cr) to a colour class, by table.

Two kinds of table, one interface (`classes`, `index(name)`, `segment(frame)`):
- `ColourTable` (thresholds, CMVision style): for each of Y, Cb and Cr a
  256-entry array of class bitmasks; a pixel belongs to the classes whose bit
  survives the AND of its three lookups, the lowest such class winning. Cheap
  and compact, but one axis-aligned box per class: real colours under real
  light are not boxes.
- `LookupTable` (a full 3-D table): one class byte per quantized colour, the top
  `bits` bits of each channel (6: 64^3 = 256 kB; 7: 128^3 = 2 MB, the
  resolution of a rUNSWift `.cal` file). One index computation and one gather
  per pixel: as vectorized as the thresholds.
Class 0 is `unknown` in both.

Both segment from pixel words (`PixelWords`): each pixel's three bytes read as
one little-endian integer (byte 0 Y, 1 Cb, 2 Cr; the bytes above belong to the
next pixel and are masked off), so a region, even every other row and column
of it, is one strided read for all three channels instead of three, and the
table index is integer arithmetic on contiguous words.

Files (`.msgpack`): {"version": 1, "classes": [names, index 1..], "y", "cb", "cr":
256-entry bitmask arrays} for thresholds; {"version": 2, "classes": [...],
"bits": 6 or 7, "lut": zlib-compressed bytes, Y-major then Cb then Cr} for a
lookup table.
"""

import zlib

import msgpack
import numpy as np

from onboard.errors import ConfigError
from onboard.safe_files import read_regular
from onboard.safe_msgpack import unpack

TABLE_VERSION = 1  # thresholds
LUT_VERSION = 2  # a 3-D lookup table
LUT_BITS = (6, 7)  # bits kept per channel
MAX_TABLE_BYTES = 64 * 1024 * 1024  # a 64^3 table of uint16 is 0.5 MB; refuse anything absurd
MAX_CLASSES = 15  # bitmasks in uint16, one bit per class
WORD = np.dtype("<i4")  # a pixel and one byte of the next; 32-bit arithmetic costs a third of 64-bit in numpy


class PixelWords:
    """An (H, W, 3) uint8 YCbCr frame's pixels as words (see the module doc), sliced like
    a 2-D array: `words[rows, cols]` (two slices) is an array of words. Every row but the
    last is read in place (a word reaches one byte into the next row); the
    last row (all rows when a row is narrower than a word) is copied into a padded
    buffer, and joined on only when a slice reaches it."""

    def __init__(self, frame):
        frame = np.ascontiguousarray(frame)
        h, w, _ = frame.shape
        self.shape = (h, w)
        self._split = h - 1 if 3 * w + 3 >= WORD.itemsize else 0  # rows read in place
        self._body = np.ndarray((self._split, w), WORD, frame, 0, (3 * w, 3))
        tail = np.zeros(3 * w * (h - self._split) + WORD.itemsize, np.uint8)
        tail[:-WORD.itemsize] = frame[self._split:].reshape(-1)
        self._tail = np.ndarray((h - self._split, w), WORD, tail, 0, (3 * w, 3))

    def __getitem__(self, key):
        rows, cols = key
        start, stop, step = rows.indices(self.shape[0])  # resolved against the frame, not the parts
        if step < 1:
            raise ValueError("pixel words are sliced with a positive step")
        split = self._split
        if start >= stop or (stop - 1 - start) // step * step + start < split:
            return self._body[start:min(stop, split):step, cols]  # no copied row in the slice: all in place
        first_tail = split + (start - split) % step if start < split else start  # the slice's first copied row
        tail = self._tail[first_tail - split:stop - split:step, cols]
        return np.concatenate((self._body[start:split:step, cols], tail)) if start < split else tail


    def grid(self, rows, col_start, col_step):
        """The words at `rows` (an increasing px index array, above the frame's last row) x
        every `col_step`-th column from `col_start`: one gather, (len(rows), columns)."""
        if rows.size and rows[-1] >= self._split:
            raise ValueError("a grid's rows stop above the frame's last row (its words reach past the frame)")
        return self._body[:, col_start::col_step][rows]  # the columns a view, the rows one gather


class _Table:
    """What both kinds share: `classes` (0 is `unknown`), `index(name)`, `save(path)` of `to_bytes()`,
    `segment(frame)` through `segment_words(PixelWords(frame)[:, :])`."""

    def segment(self, frame):
        """(..., 3) uint8 YCbCr, usually a (H, W, 3) frame -> (...) uint8 class indices (0 unknown)."""
        if frame.ndim == 3:
            return self.segment_words(PixelWords(frame)[:, :])
        return self.segment(frame.reshape(1, -1, 3)).reshape(frame.shape[:-1])

    def index(self, name) -> int:
        return self.classes.index(name)

    def save(self, path):
        with open(path, "wb") as f:
            f.write(self.to_bytes())


class ColourTable(_Table):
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
        y, cb, _ = self.luts
        self._y_cb = (cb[:, None] & y[None, :]).reshape(-1)  # Y and Cb's bits ANDed ahead, indexed Y + 256 Cb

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

    def segment_words(self, words):
        """Pixel words -> uint8 class indices of the same shape (0 unknown)."""
        bits = np.take(self._y_cb, words & 0xFFFF)  # np.take: half the cost of fancy indexing here
        bits &= np.take(self.luts[2], (words >> 16) & 0xFF)
        return np.take(self._first, bits)

    def to_lookup(self, bits=6) -> "LookupTable":
        """The same boxes as a `LookupTable` (one gather per pixel instead of three): each
        cell takes the class of its centre colour, so a box edge moves to the nearest cell
        edge (at most 2^(7 - bits) levels)."""
        s = 8 - bits
        centre = (np.arange(1 << bits, dtype=np.uint8) << s) + (1 << s >> 1)
        y, cb, cr = np.meshgrid(centre, centre, centre, indexing="ij")  # Y-major, the file's order
        return LookupTable(self.classes[1:], self.segment(np.stack((y, cb, cr), axis=-1)), bits)

    def to_bytes(self) -> bytes:
        return msgpack.packb({"version": TABLE_VERSION, "classes": self.classes[1:],
                              **{k: t.tolist() for k, t in zip(("y", "cb", "cr"), self.luts)}})


class LookupTable(_Table):
    """A full 3-D colour table: `lut` (2^bits)^3 uint8 class indices (0 unknown),
    indexed [Y >> (8 - bits)][Cb >> (8 - bits)][Cr >> (8 - bits)]."""

    def __init__(self, classes, lut, bits=6):
        if bits not in LUT_BITS:
            raise ConfigError(f"a lookup table keeps {' or '.join(map(str, LUT_BITS))} bits per channel, got {bits}")
        if len(classes) > 254:
            raise ConfigError(f"a lookup table holds at most 254 classes, got {len(classes)}")
        n = 1 << bits
        lut = np.asarray(lut, np.uint8).reshape(n, n, n)
        if lut.max(initial=0) > len(classes):
            raise ConfigError(f"the table names class {int(lut.max())} but lists {len(classes)} classes")
        self.classes = ["unknown", *classes]
        self.bits = bits
        # the one copy kept (a second, Y-major one would cost the robot 256 kB at 6 bits, 2 MB at 7)
        self._cr_major = np.ascontiguousarray(lut.transpose(2, 1, 0)).reshape(-1)  # indexed Y + n Cb + n^2 Cr

    @property
    def lut(self):
        """The table indexed [Y][Cb][Cr] (a read-only view of the one copy)."""
        n = 1 << self.bits
        view = self._cr_major.reshape(n, n, n).transpose(2, 1, 0)
        view.flags.writeable = False
        return view

    def segment_words(self, words):
        """Pixel words -> uint8 class indices of the same shape (0 unknown)."""
        s, b = 8 - self.bits, self.bits
        m = (1 << b) - 1
        a = words >> s  # Y's top bits at 0, Cb's 8 bits from b, Cr's from 2b + s
        idx = a & m
        cb = a >> s  # Cb's top bits at b
        cb &= m << b
        idx |= cb
        a >>= 2 * s  # Cr's top bits at 2b
        a &= m << (2 * b)
        idx |= a
        return np.take(self._cr_major, idx)

    def to_bytes(self) -> bytes:
        return msgpack.packb({"version": LUT_VERSION, "classes": self.classes[1:], "bits": self.bits,
                              "lut": zlib.compress(self.lut.tobytes(), 9)})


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
    if not isinstance(data, dict) or data.get("version") not in (TABLE_VERSION, LUT_VERSION):
        raise ConfigError(f"{path}: not a colour table (version {TABLE_VERSION}: thresholds, {LUT_VERSION}: a lookup table)")
    classes = data.get("classes")
    if not isinstance(classes, list) or not all(isinstance(c, str) and c for c in classes):
        raise ConfigError(f"{path}: 'classes' must be a list of names")
    if data["version"] == LUT_VERSION:
        return _lookup_table(data, classes, path)
    luts = []
    for key in ("y", "cb", "cr"):
        t = data.get(key)
        if not isinstance(t, list) or len(t) != 256 or not all(isinstance(v, int) and 0 <= v < 1 << 16 for v in t):
            raise ConfigError(f"{path}: '{key}' must be 256 bitmasks (integers 0..65535)")
        luts.append(t)
    return ColourTable(classes, *luts)


def _lookup_table(data, classes, path):
    bits = data.get("bits")
    if bits not in LUT_BITS:
        raise ConfigError(f"{path}: 'bits' must be {' or '.join(map(str, LUT_BITS))}")
    raw = data.get("lut")
    size = 1 << (3 * bits)
    try:
        lut = zlib.decompressobj().decompress(raw, size + 1) if isinstance(raw, bytes) else None
    except zlib.error as e:
        raise ConfigError(f"{path}: 'lut' is not zlib data ({e})") from None
    if lut is None or len(lut) != size:
        raise ConfigError(f"{path}: 'lut' must hold {size} class bytes (zlib-compressed)")
    return LookupTable(classes, np.frombuffer(lut, np.uint8), bits)
