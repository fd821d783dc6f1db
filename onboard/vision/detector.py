"""Vision: a YCbCr camera frame to landmark observations (bearing, raw distance,
confidence), the input the filter takes from the landmark-level simulator too.

frame -> colour classes (colour_table) -> blobs of the landmark colours (blobs;
coarse to fine: a quarter of the pixels first, then full resolution around
what was found)
-> beacons (two stacked blobs in a beacon's colour order, of matching width)
and goals (the largest remaining blob of a goal colour) -> geometry:
- bearing: the detection's centre column through the camera model and the
  head angles read at capture time;
- raw distance by similar triangles: the landmark's known height against the
  vertical angle its blob spans, d = H / (tan e_top - tan e_bottom), from the
  camera, then moved to the body origin. Not corrected here: the calibration
  polynomial (eq. 11) does that downstream.
A detection touching the image border is reported with half confidence and
no distance (its extent is unknown); a goal cut at the image's side is not
reported at all, since its centre (the landmark) is then out of view and the
visible part's centre is not it. Sanity checks drop detections whose
distance is implausible (under 0.1 m or over 12 m) or that float above the
horizon.
"""

import math
from dataclasses import dataclass

import numpy as np

from onboard.vision.blobs import Blob, blobs
from onboard.vision.camera import CameraModel, bearing_elevation, camera_position
from onboard.errors import LeggedMclError
from onboard.resources import shipped_path

MIN_RANGE, MAX_RANGE = 0.1, 12.0  # m: raw distances outside are not landmarks
CONFIDENT_PIXELS = 20.0  # apparent height (px) at which a detection's confidence reaches 1


class FrameError(LeggedMclError):
    """A camera frame of the wrong shape or type."""


@dataclass
class VisionStats:
    frames: int = 0
    bad_frames: int = 0
    detections: int = 0


class Vision:
    """`observe(frame, pan, tilt)` -> list of observation dicts (log format)."""

    def __init__(self, field, table, cam=CameraModel()):
        self.field, self.table, self.cam = field, table, cam
        self.stats = VisionStats()
        self.beacons = {}  # (top class, bottom class) -> landmark
        self.goals = {}  # class -> landmark
        for lm in field.landmarks:
            if not lm.colors or not all(c in table.classes for c in lm.colors):
                continue
            idx = tuple(table.index(c) for c in lm.colors)
            if lm.kind == "beacon" and len(idx) == 2:
                self.beacons[idx] = lm
            elif len(idx) == 1:
                self.goals[idx[0]] = lm
        self.wanted = sorted({c for pair in self.beacons for c in pair} | set(self.goals))

    def check_frame(self, frame):
        c = self.cam
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != (c.height, c.width, 3):
            shape = getattr(frame, "shape", None)
            raise FrameError(f"camera frame must be {c.height}x{c.width}x3 uint8 YCbCr, got "
                             f"{shape if shape is not None else type(frame).__name__}"
                             f"{' ' + str(frame.dtype) if isinstance(frame, np.ndarray) else ''}")

    def observe(self, frame, pan=0.0, tilt=0.0):
        """Detections in one frame; a malformed frame raises FrameError (the loop counts it)."""
        self.stats.frames += 1
        try:
            self.check_frame(frame)
        except FrameError:
            self.stats.bad_frames += 1
            raise
        regions = self._find_blobs(frame)  # [(blob, its region's class image, the region's offset)]
        found = [b for b, _, _ in regions]
        out, used = [], set()
        # beacons: a top blob directly above a bottom blob of the pair's colours
        for i, top in enumerate(found):
            for j, bottom in enumerate(found):
                if i == j or i in used or j in used or (top.cls, bottom.cls) not in self.beacons:
                    continue
                if _stacked(top, bottom):
                    lm = self.beacons[(top.cls, bottom.cls)]
                    u0, u1 = min(top.u0, bottom.u0), max(top.u1, bottom.u1)
                    det = self._detection(lm, u0, u1, top.v0, bottom.v1, pan, tilt)
                    if det is not None:
                        out.append(det)
                        used.update((i, j))
        # goals: the largest blob of a goal colour not used by a beacon
        seen_goal = set()
        for k, (b, roi, (ou, ov)) in enumerate(regions):
            if k in used or b.cls not in self.goals or b.cls in seen_goal or b.width < 3 or b.height < 3:
                continue
            seen_goal.add(b.cls)
            # a goal seen at an angle is tallest at its near post: measure its height at its centre column
            col = roi[:, min(max(int(0.5 * (b.u0 + b.u1)) - ou, 0), roi.shape[1] - 1)] == b.cls
            rows = np.flatnonzero(col)
            v0, v1 = (ov + rows[0], ov + rows[-1] + 1) if rows.size else (b.v0, b.v1)
            det = self._detection(self.goals[b.cls], b.u0, b.u1, v0, v1, pan, tilt, cut_rows=(b.v0, b.v1))
            if det is not None:
                out.append(det)
        self.stats.detections += len(out)
        return out

    def _find_blobs(self, frame):
        """Blobs of the landmark colours, coarse to fine: segment every other row and
        column (a quarter of the pixels), then each coarse blob's neighbourhood at
        full resolution, so only landmarks cost full-resolution work. Returns
        (blob in full-frame px, the class image of its region, the region's (u, v) offset)."""
        coarse = blobs(self.table.segment(frame[::2, ::2]), self.wanted, min_pixels=2)
        h, w = frame.shape[:2]
        out = []
        for c in coarse:
            u0, u1 = max(2 * c.u0 - 2, 0), min(2 * c.u1 + 2, w)
            v0, v1 = max(2 * c.v0 - 2, 0), min(2 * c.v1 + 2, h)
            roi = self.table.segment(frame[v0:v1, u0:u1])
            fine = blobs(roi, [c.cls])
            if fine:
                b = fine[0]
                out.append((Blob(b.cls, b.u0 + u0, b.u1 + u0, b.v0 + v0, b.v1 + v0, b.pixels, b.cu + u0, b.cv + v0),
                            roi, (u0, v0)))
        out.sort(key=lambda t: -t[0].pixels)
        return out

    def _detection(self, lm, u0, u1, v0, v1, pan, tilt, cut_rows=None):
        """One landmark from its image box (u0..u1, v0..v1 px, v the rows measured for
        its height; cut_rows the rows of the whole blob, for the border test)."""
        cam = self.cam
        r0, r1 = cut_rows or (v0, v1)
        cut_side = u0 <= 0 or u1 >= cam.width
        cut = cut_side or r0 <= 0 or r1 >= cam.height
        uc = 0.5 * (u0 + u1)
        if cut_side and lm.kind == "goal":
            return None  # the goal's centre (the landmark) is not in view: the visible part's centre is not it
        b_cam, e = bearing_elevation(cam, np.array([uc, uc]), np.array([v0, v1]), pan, tilt)
        e_top, e_bottom = float(e[0]), float(e[1])
        if e_bottom > math.radians(5.0):  # landmarks stand on the ground: the bottom cannot float above the horizon
            return None
        span = math.tan(e_top) - math.tan(e_bottom)
        if span <= 0:
            return None
        # similar triangles: horizontal distance from the camera to the surface seen, plus the
        # way to the landmark's axis (a beacon is a cylinder; a goal's panel lies on its line)
        d_cam = lm.height / span + (lm.width / 2 if lm.kind == "beacon" else 0.0)
        if not MIN_RANGE <= d_cam <= MAX_RANGE:
            return None
        # from the camera to the body origin
        cp = camera_position(cam, pan, tilt)
        bx, by = cp[0] + d_cam * math.cos(b_cam[0]), cp[1] + d_cam * math.sin(b_cam[0])
        conf = min(1.0, (v1 - v0) / CONFIDENT_PIXELS)
        if cut:
            conf *= 0.5
        return {"landmark": lm.id, "bearing": round(math.atan2(by, bx), 6),
                "distance": None if cut else round(math.hypot(bx, by), 6), "confidence": round(conf, 4)}


def _stacked(top, bottom):
    """A beacon's bands: `top` just above `bottom`, overlapping columns, similar widths."""
    if top.cv >= bottom.cv:
        return False
    gap = bottom.v0 - top.v1
    if gap < -2 or gap > 2 + 0.25 * max(top.height, bottom.height):
        return False
    overlap = min(top.u1, bottom.u1) - max(top.u0, bottom.u0)
    if overlap < 0.5 * min(top.width, bottom.width):
        return False
    return 0.4 <= top.width / max(bottom.width, 1) <= 2.5



def frame_record(t, frame, pan, tilt):
    """A log `frame` record for a YCbCr frame and the head angles at capture (rad)."""
    h, w, _ = frame.shape
    return {"type": "frame", "t": t, "width": w, "height": h, "format": "ycbcr", "pan": float(pan),
            "tilt": float(tilt), "data": frame.tobytes()}


def frame_from_record(rec):
    """(frame (H, W, 3) uint8, pan, tilt) from a `frame` record; FrameError naming the problem."""
    try:
        w, h, data = int(rec["width"]), int(rec["height"]), rec["data"]
        pan, tilt = float(rec.get("pan", 0.0)), float(rec.get("tilt", 0.0))
    except (KeyError, TypeError, ValueError, OverflowError) as e:
        raise FrameError(f"frame record: missing or bad field ({type(e).__name__}: {e})") from None
    if rec.get("format", "ycbcr") != "ycbcr":
        raise FrameError(f"frame record: unsupported format {rec.get('format')!r} (this reader reads ycbcr)")
    if not isinstance(data, (bytes, bytearray)) or len(data) != w * h * 3:
        n = len(data) if isinstance(data, (bytes, bytearray)) else type(data).__name__
        raise FrameError(f"frame record: {w}x{h} YCbCr needs {w * h * 3} bytes of data, got {n}")
    return np.frombuffer(data, np.uint8).reshape(h, w, 3), pan, tilt


SIM_COLOUR_TABLE = shipped_path("configs", "colours-sim.msgpack")


def default_vision(field, table_path=None, cam=CameraModel()):
    """Vision with a colour table file (default: the simulator's, shipped in onboard/data/configs/)."""
    from onboard.vision.colour_table import load_colour_table

    return Vision(field, load_colour_table(table_path or SIM_COLOUR_TABLE), cam)


def observe_frame_record(vision, rec):
    """The observations vision finds in a log `frame` record (FrameError when it is malformed)."""
    frame, pan, tilt = frame_from_record(rec)
    return vision.observe(frame, pan, tilt)


class CameraReader:
    """Observations from camera records of either kind, for readers of logs and HAL
    streams: a `landmarks` record's list as it is, or what vision finds in a
    `frame` record (the Vision made on the first frame, the simulator's colour
    table unless one is given)."""

    def __init__(self, field, vision=None):
        self.field, self._vision = field, vision
        self.bad_frames = 0
        self.last_error = None  # why the latest malformed frame was (one line)

    @property
    def vision(self):
        if self._vision is None:
            self._vision = default_vision(self.field)
        return self._vision

    def observations(self, rec):
        """The observations of a camera record; None for other records and for a
        malformed frame (counted in `bad_frames`)."""
        kind = rec.get("type")
        if kind == "landmarks":
            return rec.get("observations", [])
        if kind != "frame":
            return None
        try:
            return observe_frame_record(self.vision, rec)
        except FrameError as e:
            self.bad_frames += 1
            self.last_error = str(e)
            return None
