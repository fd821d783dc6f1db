"""Camera frames from files, off-board (Pillow, in the tools extra).

- PNG, PPM (and whatever else Pillow reads): `pixels="ycbcr"` (the default) takes the
  three channels as Y, Cb, Cr as they are (Tekkotsu's EasyTrain stores the ERS-7's
  frames so); `pixels="rgb"` converts an ordinary RGB image (JPEG's full-range BT.601).
- `.yuv` / `.raw`: the robot's raw frames, interleaved Y, Cb, Cr bytes, exactly
  width x height x 3 of the camera model.
"""

from pathlib import Path

import numpy as np

from onboard.errors import LeggedMclError
from onboard.safe_files import read_regular

PIXELS = ("ycbcr", "rgb")
RAW_SUFFIXES = (".yuv", ".raw")
MAX_FRAME_BYTES = 64 * 1024 * 1024


def rgb_to_ycbcr(rgb):
    """(..., 3) uint8 RGB -> YCbCr (JPEG / BT.601 full range)."""
    x = np.asarray(rgb, float)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cb = 128 - 0.168736 * r - 0.331264 * g + 0.5 * b
    cr = 128 + 0.5 * r - 0.418688 * g - 0.081312 * b
    return np.clip(np.rint(np.stack([y, cb, cr], -1)), 0, 255).astype(np.uint8)


def ycbcr_to_rgb(ycc):
    x = np.asarray(ycc, float)
    y, cb, cr = x[..., 0], x[..., 1] - 128, x[..., 2] - 128
    rgb = np.stack([y + 1.402 * cr, y - 0.344136 * cb - 0.714136 * cr, y + 1.772 * cb], -1)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def read_frame(path, pixels="ycbcr", width=208, height=160):
    """One frame as (height, width, 3) uint8 YCbCr; LeggedMclError naming the file."""
    path = Path(path)
    if pixels not in PIXELS:
        raise LeggedMclError(f"--pixels must be one of {', '.join(PIXELS)}")
    try:
        raw = read_regular(path, MAX_FRAME_BYTES)
    except OSError as e:
        raise LeggedMclError(f"{path}: cannot read: {e.strerror or e}") from None
    if path.suffix.lower() in RAW_SUFFIXES:
        if len(raw) != width * height * 3:
            raise LeggedMclError(f"{path}: a raw frame of {width}x{height} YCbCr has {width * height * 3} bytes, "
                                 f"this one {len(raw)}")
        return np.frombuffer(raw, np.uint8).reshape(height, width, 3).copy()
    try:
        import io

        from PIL import Image, UnidentifiedImageError
    except ImportError:
        raise LeggedMclError("reading PNG/PPM frames needs Pillow: pip install -e '.[tools]'") from None
    try:
        with Image.open(io.BytesIO(raw)) as im:
            im.load()
            if im.mode not in ("RGB", "RGBA", "L", "P"):
                raise LeggedMclError(f"{path}: a {im.mode} image; frames are 3-channel (or grey)")
            data = np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError, ValueError) as e:
        raise LeggedMclError(f"{path}: not an image Pillow reads ({type(e).__name__}: {e})"[:300]) from None
    return rgb_to_ycbcr(data) if pixels == "rgb" else np.ascontiguousarray(data)


PALETTE = np.array([[40, 40, 40], [255, 110, 180], [240, 220, 0], [40, 90, 255], [250, 250, 250], [30, 160, 60],
                    [255, 140, 0], [160, 60, 200], [200, 30, 30], [0, 200, 200], [120, 120, 0], [0, 0, 0],
                    [150, 150, 255], [255, 200, 150], [90, 60, 30], [128, 128, 128]], np.uint8)
COLOURS = {"pink": 1, "yellow": 2, "blue": 3, "white": 4, "green": 5, "orange": 6}  # their natural look


def segmented_rgb(classes_img, names):
    """A class image as RGB: `unknown` dark, each class in a colour like its name's, others from
    the rest of the palette."""
    spare = len(PALETTE) - len(COLOURS) - 1  # the palette's entries after unknown's and the named ones
    slots = [0 if k == 0 else COLOURS.get(n, len(COLOURS) + 1 + k % spare) for k, n in enumerate(names)]
    return PALETTE[np.array(slots)][np.asarray(classes_img)]


def write_png(path, rgb):
    from PIL import Image

    try:
        Image.fromarray(np.asarray(rgb, np.uint8)).save(path)
    except OSError as e:
        raise LeggedMclError(f"{path}: cannot write: {e.strerror or e}") from None
