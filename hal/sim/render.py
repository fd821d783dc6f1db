"""Image-level simulator: YCbCr frames of the field from a robot pose and head angles.

Ray casting, vectorized over the frame's pixels: every pixel's ray (camera
model, `onboard.vision.camera`) is intersected with the carpet (green, with white
lines), the walls around it (white, 0.3 m high), the beacons (vertical
cylinders: a white pole, then their two colour bands, bottom to top) and the
goals (coloured panels on the goal lines); the nearest hit gives the colour.
Above the walls is the hall (grey). The camera is not perfect: the image is
blurred (a point spread of about a pixel), so landmark edges bleed into their
neighbours as a small camera's lens and sensor make them do (segmentation then finds blobs about a pixel bigger,
the source of vision's range-dependent distance bias), and every pixel gets
Gaussian noise.
"""

import math
from dataclasses import dataclass

import numpy as np

from onboard.vision.camera import CameraModel, camera_position, pixel_rays

# Colours as (R, G, B); frames are YCbCr (BT.601, full range).
PALETTE_RGB = {
    "green": (40, 130, 50),
    "white": (235, 235, 235),
    "pink": (245, 95, 180),
    "yellow": (235, 215, 40),
    "blue": (35, 75, 205),
    "hall": (95, 90, 85),
}
LINE_WIDTH = 0.025  # m
WALL_HEIGHT = 0.3  # m
POLE_HEIGHT = 0.1  # m of white pole under a beacon's colour bands


def rgb_to_ycbcr(rgb):
    r, g, b = (np.asarray(rgb, float)[..., k] for k in range(3))
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cb = 128 - 0.168736 * r - 0.331264 * g + 0.5 * b
    cr = 128 + 0.5 * r - 0.418688 * g - 0.081312 * b
    return np.stack([y, cb, cr], axis=-1)


PALETTE = {name: rgb_to_ycbcr(rgb) for name, rgb in PALETTE_RGB.items()}
LABELS = tuple(PALETTE)  # label image values: indices into this


@dataclass(frozen=True)
class RenderConfig:
    noise_sigma: float = 3.0  # per channel, grey levels
    blur_passes: int = 2  # of the 3x3 binomial kernel: 2 is a point spread of about 1 px (sigma)


class Renderer:
    """`frame(pose, pan, tilt, rng)` -> (height, width, 3) uint8 YCbCr."""

    def __init__(self, field, cam=CameraModel(), cfg=RenderConfig()):
        self.field, self.cam, self.cfg = field, cam, cfg
        vv, uu = np.mgrid[0:cam.height, 0:cam.width]
        self._u, self._v = uu.ravel() + 0.5, vv.ravel() + 0.5

    def frame(self, pose, pan=0.0, tilt=0.0, rng=None):
        return self.frame_and_labels(pose, pan, tilt, rng)[0]

    def frame_and_labels(self, pose, pan=0.0, tilt=0.0, rng=None):
        """The frame and its ground-truth label image: (H, W) indices into LABELS
        (what each pixel shows before the blur), for training colour tables."""
        cam, f = self.cam, self.field
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        rays = pixel_rays(cam, self._u, self._v, pan, tilt)  # body frame
        dx, dy, dz = c * rays[0] - s * rays[1], s * rays[0] + c * rays[1], rays[2]  # field frame
        cp = camera_position(cam, pan, tilt)
        ox, oy, oz = x + c * cp[0] - s * cp[1], y + s * cp[0] + c * cp[1], cp[2]
        n = dx.size
        depth = np.full(n, np.inf)
        colour = np.tile(PALETTE["hall"], (n, 1))
        label = np.full(n, LABELS.index("hall"), np.uint8)

        def paint(t, mask, name, names=None):
            """Paint `name` where `mask` hits nearer than what is there; `names` (n,) per-pixel label indices."""
            hit = mask & (t > 1e-6) & (t < depth)
            depth[hit] = t[hit]
            if names is None:
                colour[hit] = PALETTE[name]
                label[hit] = LABELS.index(name)
            else:
                colour[hit] = np.array([PALETTE[k] for k in LABELS])[names[hit]]
                label[hit] = names[hit]

        with np.errstate(divide="ignore", invalid="ignore"):
            # carpet and lines
            t = np.where(dz < 0, -oz / dz, np.inf)
            gx, gy = ox + t * dx, oy + t * dy
            xmin, xmax, ymin, ymax = f.carpet
            on = (gx >= xmin) & (gx <= xmax) & (gy >= ymin) & (gy <= ymax)
            hl, hw, w = f.length / 2, f.width / 2, LINE_WIDTH / 2
            line = ((np.abs(np.abs(gx) - hl) < w) & (np.abs(gy) <= hw + w)) | \
                   ((np.abs(np.abs(gy) - hw) < w) & (np.abs(gx) <= hl + w)) | \
                   ((np.abs(gx) < w) & (np.abs(gy) <= hw))
            ground = np.where(line, LABELS.index("white"), LABELS.index("green")).astype(np.uint8)
            paint(t, on, None, ground)
            # walls at the carpet's edge
            for plane, d_axis, o_axis, lo, hi, other_o, other_d in (
                    (xmin, dx, ox, ymin, ymax, oy, dy), (xmax, dx, ox, ymin, ymax, oy, dy),
                    (ymin, dy, oy, xmin, xmax, ox, dx), (ymax, dy, oy, xmin, xmax, ox, dx)):
                t = (plane - o_axis) / d_axis
                along, z = other_o + t * other_d, oz + t * dz
                paint(t, (along >= lo) & (along <= hi) & (z >= 0) & (z <= WALL_HEIGHT), "white")
            for lm in f.landmarks:
                if not lm.colors:
                    continue
                if lm.kind == "beacon":
                    self._beacon(lm, ox, oy, oz, dx, dy, dz, paint)
                else:
                    self._goal(lm, ox, oy, oz, dx, dy, dz, paint)
        labels = label.reshape(cam.height, cam.width)
        img = colour.reshape(cam.height, cam.width, 3)
        for _ in range(self.cfg.blur_passes):
            img = _blur3(img)
        if rng is not None and self.cfg.noise_sigma > 0:
            img = img + self.cfg.noise_sigma * rng.standard_normal(img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8), labels

    @staticmethod
    def _beacon(lm, ox, oy, oz, dx, dy, dz, paint):
        """A vertical cylinder: white pole, then the bands bottom to top (colors are listed top first)."""
        r = lm.width / 2
        px, py = ox - lm.x, oy - lm.y
        a = dx * dx + dy * dy
        b = 2 * (px * dx + py * dy)
        disc = b * b - 4 * a * (px * px + py * py - r * r)
        t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        z = oz + t * dz
        band = lm.height / len(lm.colors)
        pole = lm.base or POLE_HEIGHT  # the field's pole height (older fields: the default)
        paint(t, (z >= 0) & (z < pole), "white")
        for k, name in enumerate(reversed(lm.colors)):
            z0 = pole + k * band
            paint(t, (z >= z0) & (z < z0 + band), name)

    @staticmethod
    def _goal(lm, ox, oy, oz, dx, dy, dz, paint):
        """A coloured panel across the goal mouth, on the goal line (x = lm.x)."""
        t = (lm.x - ox) / dx
        along, z = oy + t * dy, oz + t * dz
        paint(t, (np.abs(along - lm.y) <= lm.width / 2) & (z >= 0) & (z <= lm.height), lm.colors[0])


def _blur3(img):
    """3x3 binomial blur ([1 2 1]/4 each way), edges repeated."""
    p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    rows = 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]
    return 0.25 * rows[:, :-2] + 0.5 * rows[:, 1:-1] + 0.25 * rows[:, 2:]


# The colour table for these colours: (Y, Cb, Cr) ranges, inclusive, in priority order,
# shipped as onboard/data/configs/colours-sim.msgpack compiled to a lookup table of
# SIM_TABLE_BITS bits per channel (what a robot runs; 99.9 % of rendered pixels classed alike). Generous, as tables trained
# for robust detection are: a pixel about half a landmark's colour counts.
SIM_COLOUR_RANGES = {
    "pink": ((80, 225), (116, 185), (146, 240)),
    "yellow": ((130, 255), (0, 104), (131, 190)),
    "blue": ((20, 160), (146, 250), (50, 122)),
    "white": ((185, 255), (108, 148), (108, 148)),
    "green": ((45, 150), (75, 124), (65, 114)),
}


SIM_TABLE_BITS = 6


def sim_colour_table():
    """The boxes as a threshold table (`.to_lookup(SIM_TABLE_BITS)` is the shipped file)."""
    from onboard.vision.colour_table import ColourTable

    return ColourTable.from_ranges(SIM_COLOUR_RANGES)
