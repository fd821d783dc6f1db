"""Reading map_server's files on the robot, with the standard library and numpy only.

- `read_map_yaml`: the YAML subset map YAMLs use: `key: value` lines, values
  numbers, booleans (true/false, yes/no, on/off), quoted or bare strings and
  flow lists (`[1, 2, 0]`, nested), or a block list (`key:` then indented
  `- item` lines, items scalars or flow lists). Anything else is refused with
  its line number.
- `read_map_image`: PGM (P5 binary and P2 text, 8 and 16 bit) and PNG
  (grey, grey + alpha, RGB, RGBA, palette; 1 to 16 bits; not interlaced),
  decoded with zlib and vectorized unfiltering. Returns the image's shade,
  0 black .. 1 white, colours averaged over their channels as map_server
  does, and its alpha (None when the image has none), row 0 at the top.
"""

import ast
import struct
import zlib

import numpy as np

from onboard.errors import ConfigError
from onboard.safe_files import read_regular

MAX_YAML_BYTES = 64 * 1024  # a map YAML is a dozen lines
MAX_IMAGE_BYTES = 512 * 1024 * 1024
MAX_CELLS = 12000 * 12000  # 600 m square at 5 cm: anything larger is refused before it is decoded
_BOOLS = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False}


def _scalar(text):
    """A YAML scalar or flow list as a Python value."""
    t = text.strip()
    if t.lower() in _BOOLS:
        return _BOOLS[t.lower()]
    if t.lower() in ("null", "~", ""):
        return None
    if t.startswith("["):
        body = t.replace("true", "True").replace("false", "False")
        return ast.literal_eval(body)  # numbers and nested lists (a SyntaxError/ValueError names the line)
    try:
        return ast.literal_eval(t)  # numbers, quoted strings
    except (ValueError, SyntaxError):
        return t.strip("'\"")  # a bare string (the image name)


def read_map_yaml(path):
    """A map YAML (see the module doc) as a dict; ConfigError naming the file and line."""
    try:
        text = read_regular(path, MAX_YAML_BYTES, text=True)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (map YAML)") from None
    out, block = {}, None  # block: the key whose block list is being read
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split(" #", 1)[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if not line.strip() or line.strip() == "---":
            continue
        stripped = line.strip()
        if stripped.startswith("- ") or stripped == "-":
            if block is None or line[:1] not in (" ", "-"):
                raise ConfigError(f"{path}: line {n}: a list item outside a list")
            try:
                out[block].append(_scalar(stripped[1:]))
            except (ValueError, SyntaxError):
                raise ConfigError(f"{path}: line {n}: cannot read list item {stripped[1:].strip()!r}") from None
            continue
        if line[:1] in (" ", "\t"):
            raise ConfigError(f"{path}: line {n}: nested mappings are not part of a map YAML")
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise ConfigError(f"{path}: line {n}: expected 'key: value'")
        key = key.strip()
        if not value.strip():
            out[key], block = [], key  # a block list follows (or nothing: an empty list)
            continue
        block = None
        try:
            out[key] = _scalar(value)
        except (ValueError, SyntaxError):
            raise ConfigError(f"{path}: line {n}: cannot read the value of '{key}': {value.strip()!r}") from None
    return out


def read_map_image(path):
    """(shade (H, W) float64 0..1, alpha (H, W) float64 0..1 or None) of a PGM or PNG file."""
    try:
        data = read_regular(path, MAX_IMAGE_BYTES)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except ValueError:  # e.g. a NUL in the image name
        raise ConfigError(f"{path!r}: not a usable file name") from None
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return read_png(data, path)
    if data[:2] in (b"P5", b"P2"):
        return read_pgm(data, path), None
    kind = {b"BM": "BMP", b"\xff\xd8": "JPEG", b"GI": "GIF", b"II": "TIFF", b"MM": "TIFF", b"P6": "PPM (colour)",
            b"P3": "PPM (colour)", b"P4": "PBM", b"P1": "PBM"}.get(data[:2], f"starting {data[:8]!r}")
    raise ConfigError(f"{path}: unsupported map image format ({kind}); convert it to PNG or PGM")


def _check_size(path, w, h):
    if w <= 0 or h <= 0 or w * h > MAX_CELLS:
        raise ConfigError(f"{path}: a {w}x{h} image is not a usable map (at most {MAX_CELLS} cells)")


def read_pgm(data, path):
    """A PGM's shade (P5 binary or P2 text, maxval up to 65535; 16-bit samples big-endian)."""
    tokens, pos = [], 0
    while len(tokens) < 4:  # magic, width, height, maxval; '#' comments allowed
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.find(b"\n", pos) + 1 or len(data)
            continue
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        if end == pos:
            raise ConfigError(f"{path}: truncated PGM header")
        tokens.append(data[pos:end])
        pos = end
    magic = tokens[0]
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise ConfigError(f"{path}: bad PGM header {tokens!r}") from None
    if not 0 < maxval <= 65535:
        raise ConfigError(f"{path}: PGM maxval must be 1..65535, got {maxval}")
    _check_size(path, w, h)
    if magic == b"P5":
        dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
        need = pos + 1 + w * h * dtype.itemsize
        pixels = np.frombuffer(data, dtype, count=w * h, offset=pos + 1) if len(data) >= need else None
    else:
        values = data[pos:].split()
        try:
            pixels = np.array(values[:w * h], np.int64) if len(values) >= w * h else None
        except ValueError:
            raise ConfigError(f"{path}: P2 PGM data must be integers") from None
    if pixels is None:
        raise ConfigError(f"{path}: PGM data shorter than {w}x{h}")
    if pixels.max(initial=0) > maxval:
        raise ConfigError(f"{path}: PGM sample above its maxval {maxval}")
    return pixels.reshape(h, w) / float(maxval)


_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per pixel
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}


def read_png(data, path):
    """A PNG's (shade, alpha): chunks checked by CRC, IDAT inflated with zlib (bounded by
    the size the header promises), scanlines unfiltered (`unfilter`)."""
    pos, chunks = 8, {}
    idat = []
    while pos + 12 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if len(body) != length or pos + 12 + length > len(data):
            raise ConfigError(f"{path}: PNG chunk {kind!r} is truncated")
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        if zlib.crc32(kind + body) != crc:
            raise ConfigError(f"{path}: PNG chunk {kind!r} fails its CRC (a damaged file)")
        if kind == b"IDAT":
            idat.append(body)
        else:
            chunks.setdefault(kind, body)
        pos += 12 + length
        if kind == b"IEND":
            break
    header = chunks.get(b"IHDR")
    if header is None or len(header) != 13 or not idat:
        raise ConfigError(f"{path}: not a complete PNG (no IHDR or no image data)")
    w, h, depth, colour, compression, filtering, interlace = struct.unpack(">IIBBBBB", header)
    if colour not in _PNG_CHANNELS or depth not in _PNG_DEPTHS[colour] or compression or filtering:
        raise ConfigError(f"{path}: unsupported PNG (colour type {colour}, bit depth {depth})")
    if interlace:
        raise ConfigError(f"{path}: interlaced PNG is not supported; save the map without interlacing")
    _check_size(path, w, h)
    channels = _PNG_CHANNELS[colour]
    row_bytes = (w * channels * depth + 7) // 8
    expected = h * (row_bytes + 1)
    try:
        inflater = zlib.decompressobj()
        raw = inflater.decompress(b"".join(idat), expected + 1)
    except zlib.error as e:
        raise ConfigError(f"{path}: PNG image data is not valid zlib data ({e})") from None
    if len(raw) != expected:
        raise ConfigError(f"{path}: PNG image data holds {len(raw)} bytes, its {w}x{h} header needs {expected}")
    rows = np.frombuffer(raw, np.uint8).reshape(h, row_bytes + 1)
    if rows[:, 0].max() > 4:
        raise ConfigError(f"{path}: PNG scanline filter {int(rows[:, 0].max())} is not one of 0..4")
    pixels = unfilter(rows[:, 0], rows[:, 1:], max(1, channels * depth // 8))
    samples = _samples(pixels, w, channels, depth)  # (H, W, channels), integers
    top = float((1 << depth) - 1)
    alpha = None
    if colour == 3:
        palette = np.frombuffer(chunks.get(b"PLTE", b""), np.uint8)
        if palette.size == 0 or palette.size % 3:
            raise ConfigError(f"{path}: palette PNG without a valid PLTE chunk")
        palette = palette.reshape(-1, 3)
        index = samples[..., 0]
        if index.max() >= len(palette):
            raise ConfigError(f"{path}: PNG pixel names palette entry {int(index.max())} of {len(palette)}")
        shade = palette.mean(axis=1)[index] / 255.0
        trns = np.frombuffer(chunks.get(b"tRNS", b""), np.uint8)
        if trns.size:
            table = np.full(len(palette), 255, np.uint8)
            table[:min(trns.size, len(palette))] = trns[:len(palette)]
            alpha = table[index] / 255.0
        return shade, alpha
    if colour in (2, 6):
        shade = samples[..., :3].mean(axis=2)
        shade /= top
    else:
        shade = samples[..., 0] * (1.0 / top)  # one float array: a 2048 x 2048 map's is 32 MB
    if colour in (4, 6):
        alpha = samples[..., -1] / top
    elif b"tRNS" in chunks:  # one fully transparent grey or colour value
        key = np.frombuffer(chunks[b"tRNS"], ">u2")
        if key.size == samples.shape[-1]:
            alpha = np.where((samples == key).all(axis=2), 0.0, 1.0)
    return shade, alpha


def _samples(pixels, w, channels, depth):
    """Unfiltered scanline bytes (H, row_bytes) -> samples (H, W, channels) as integers."""
    h = pixels.shape[0]
    if depth == 8:
        return pixels[:, :w * channels].reshape(h, w, channels)
    if depth == 16:
        return pixels[:, :2 * w * channels].copy().view(">u2").reshape(h, w, channels)
    bits = np.unpackbits(pixels, axis=1)[:, :w * depth].reshape(h, w, depth)  # MSB first, as PNG packs them
    weights = (1 << np.arange(depth - 1, -1, -1)).astype(np.uint8)
    return (bits * weights).sum(axis=2, dtype=np.uint8)[..., None]


def unfilter(kinds, rows, bpp):
    """PNG scanlines (H, N) uint8 with their filter kinds (H,) -> the image bytes.
    Each byte depends on the one `bpp` to its left, the one above and the one above-left
    (the filters None, Sub, Up, Average, Paeth), so all bytes on one anti-diagonal of the
    (row, pixel) grid are independent: the rows are unfiltered one anti-diagonal at a time,
    vectorized along it (H + W steps, not H x W)."""
    h, n = rows.shape
    if not kinds.any():
        return rows
    wp = n // bpp  # pixels per row (bpp divides the row for every byte-aligned type)
    x = rows.reshape(h, wp, bpp).astype(np.int16)
    rec = np.zeros((h + 1) * (wp + 1) * bpp, np.int16).reshape((h + 1) * (wp + 1), bpp)  # a zero row and column
    r_all = np.arange(h)
    x_flat = x.reshape(h * wp, bpp)
    for k in range(h + wp - 1):
        r = r_all[max(0, k - wp + 1):min(h, k + 1)]  # rows on this anti-diagonal; their pixel is k - r
        at = r * wp + (k + wp + 2)  # (r + 1) (wp + 1) + (k - r + 1): the pixel in the padded grid
        a, b, c = rec[at - 1], rec[at - wp - 1], rec[at - wp - 2]  # left, up, up-left
        kind = kinds[r]
        pa, pb, pc = np.abs(b - c), np.abs(a - c), np.abs(a + b - 2 * c)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        pred = np.stack((np.zeros_like(a), a, b, (a + b) >> 1, paeth))[kind, np.arange(r.size)]
        rec[at] = (x_flat[r * wp + (k - r)] + pred) & 0xFF
    out = rec.reshape(h + 1, wp + 1, bpp)[1:, 1:].astype(np.uint8).reshape(h, wp * bpp)
    return out
