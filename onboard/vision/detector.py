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
from itertools import chain

import numpy as np

from onboard.vision.blobs import blobs, region_blob
from onboard.vision.colour_table import PixelWords
from onboard.vision.camera import CameraModel, camera_xyz, point_angles
from onboard.vision.config import REASONS, VisionConfig
from onboard.vision.scan_grid import GridCache, farthest_sighting
from onboard.errors import LeggedMclError
from onboard.resources import shipped_path

RANKED_POOL = 64  # grid blobs ranked per frame at most (the largest): bounds the pairing's cost in clutter
RANKED_BY_LOOPS = 12  # up to this many, ranked in plain Python (numpy's per-call cost dominates there)
CONFIDENT_PIXELS = 20.0  # apparent height (px) at which a detection's confidence reaches 1


class FrameError(LeggedMclError):
    """A camera frame of the wrong shape or type."""


@dataclass
class VisionStats:
    frames: int = 0
    bad_frames: int = 0
    detections: int = 0
    candidates: int = 0  # grid blobs that could be landmarks
    candidate_pixels: int = 0  # pixels classified looking closer at them
    capped_frames: int = 0  # frames with more candidates than the cap lets vision look at
    candidates_skipped: int = 0  # candidates those frames left unlooked at (the lowest ranked)


class Vision:
    """`observe(frame, pan, tilt)` -> list of observation dicts (log format)."""

    def __init__(self, field, table, cam=CameraModel(), cfg=VisionConfig()):
        self.field, self.table, self.cam, self.cfg = field, table, cam, cfg
        self.stats = VisionStats()
        self.rejected = dict.fromkeys(REASONS, 0)  # candidates not reported, by the check they failed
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
        self.green = table.index(cfg.green) if cfg.green in table.classes else None
        n = len(table.classes)
        self._pair_classes = np.zeros((n, n), bool)  # [top, bottom]: a beacon's colour order
        for top, bottom in self.beacons:
            self._pair_classes[top, bottom] = True
        self._goal_classes = np.zeros(n, bool)
        self._goal_classes[list(self.goals)] = True
        self._horizon_tan = math.tan(cfg.horizon)
        self.grids = GridCache(cam, field, cfg.min_range, cfg.scan_range or min(farthest_sighting(field), cfg.max_range),
                               cfg.scan_margin, cfg.scan_hits, cfg.scan_max_step)
        self.warnings = []  # what makes some landmarks unseeable with this table (one line each)
        if self.goals and self.green is None and cfg.goal_green_below > 0:
            self.warnings.append(f"the colour table has no '{cfg.green}' class ([vision] green): no goal can be "
                                 "checked standing on the field, so none is reported")
        missing = sorted({c for lm in field.landmarks for c in lm.colors if c not in table.classes})
        if missing:
            self.warnings.append(f"the colour table has no class {', '.join(missing)}: landmarks of those colours "
                                 "are never seen")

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
        words = PixelWords(frame)  # the frame's pixels as words, read once (colour_table)
        regions = self._find_blobs(words, tilt)  # [(blob, its region's class image, the region's offset)]
        found = [b for b, _, _ in regions]
        out, used = [], set()
        # beacons: a top blob directly above a bottom blob of the pair's colours
        for i, top in enumerate(found):
            for j, bottom in enumerate(found):
                if i == j or i in used or j in used or (top.cls, bottom.cls) not in self.beacons \
                        or not _above(top, bottom):
                    continue
                reason, margins = self._bands(top, bottom)
                if reason is None:
                    lm = self.beacons[(top.cls, bottom.cls)]
                    u0, u1 = min(top.u0, bottom.u0), max(top.u1, bottom.u1)
                    det, reason = self._detection(lm, u0, u1, top.v0, bottom.v1, pan, tilt, margins=margins)
                    if det is not None:
                        out.append(det)
                        used.update((i, j))
                if reason is not None:
                    self.rejected[reason] += 1
        # goals: the largest blob of a goal colour not used by a beacon
        seen_goal = set()
        for k, (b, roi, (ou, ov)) in enumerate(regions):
            if k in used or b.cls not in self.goals or b.cls in seen_goal or b.width < 3 or b.height < 3:
                continue
            seen_goal.add(b.cls)
            det, reason = self._goal(words, self.goals[b.cls], b, roi, (ou, ov), pan, tilt)
            if det is not None:
                out.append(det)
            else:
                self.rejected[reason] += 1
        self.stats.detections += len(out)
        return out

    def _bands(self, top, bottom):
        """A beacon's two bands: (the check they fail or None, their margins)."""
        c = self.cfg
        gap = bottom.v0 - top.v1
        allowed = 2 + c.band_gap * max(top.height, bottom.height)
        if gap > allowed:
            return "band_gap", ()
        ratio = max(top.width, bottom.width) / max(min(top.width, bottom.width), 1)
        if ratio > c.band_width_ratio:
            return "band_widths", ()
        offset = abs(top.cu - bottom.cu)
        allowed_offset = 1.0 + c.band_offset * 0.5 * (top.width + bottom.width)
        if offset > allowed_offset:  # one above the other on one axis
            return "band_offset", ()
        cut = top.v0 <= 0 or bottom.v1 >= self.cam.height  # a band cut by the border is shorter than it is
        heights = max(top.height, bottom.height) / max(min(top.height, bottom.height), 1)
        if heights > c.band_height_ratio and not cut:  # the two bands are the same height on the real beacon
            return "band_heights", ()
        fill = min(top.pixels / max(top.width * top.height, 1), bottom.pixels / max(bottom.width * bottom.height, 1))
        if fill < c.band_fill:  # a band seen is a solid rectangle, a speckle is not
            return "band_fill", ()
        return None, (_log_margin(ratio, c.band_width_ratio),
                      _log_margin(heights, c.band_height_ratio) if not cut else 1.0, 1.0 - offset / allowed_offset,
                      1.0 - max(gap, 0) / allowed, (fill - c.band_fill) / max(1.0 - c.band_fill, 1e-9))

    def _goal(self, words, lm, b, roi, offset, pan, tilt):
        """A goal from its blob: (detection, None) or (None, the check it failed)."""
        cam, c = self.cam, self.cfg
        if b.u0 <= 0 or b.u1 >= cam.width:
            return None, "goal_cut_at_side"  # its centre (the landmark) is not in view: the visible part's is not it
        if b.v1 >= cam.height:
            return None, "goal_bottom_unseen"  # where it meets the ground is not in view: cannot be checked
        margins = []
        if c.goal_green_below > 0:  # a goal stands on the field: green just under its bottom edge
            if self.green is None:  # a table without the field's colour: no goal can be checked
                return None, "goal_not_on_green"
            mid0, mid1 = b.u0 + b.width // 4, b.u1 - b.width // 4
            below = self.table.segment_words(words[b.v1:b.v1 + c.green_rows, mid0:max(mid1, mid0 + 1)])
            share = float(np.mean(below == self.green)) if below.size else 0.0
            if share < c.goal_green_below:
                return None, "goal_not_on_green"
            margins.append((share - c.goal_green_below) / max(1.0 - c.goal_green_below, 1e-9))
        # a goal seen at an angle is tallest at its near post: measure its height at its centre column
        ou, ov = offset
        col = roi[:, min(max(int(0.5 * (b.u0 + b.u1)) - ou, 0), roi.shape[1] - 1)] == b.cls
        rows = np.flatnonzero(col)
        v0, v1 = (ov + rows[0], ov + rows[-1] + 1) if rows.size else (b.v0, b.v1)
        if b.v0 > 0:  # its top in view too: its shape can be checked
            aspect = (b.width / max(v1 - v0, 1)) / (lm.width / lm.height)
            if aspect > c.goal_aspect:
                return None, "goal_aspect"
            margins.append(_log_margin(max(aspect, 1.0), c.goal_aspect))
        return self._detection(lm, b.u0, b.u1, v0, v1, pan, tilt, cut_rows=(b.v0, b.v1), margins=margins,
                               blob_width=b.width)

    def _detection(self, lm, u0, u1, v0, v1, pan, tilt, cut_rows=None, margins=(), blob_width=None):
        """One landmark from its image box (u0..u1, v0..v1 px, v the rows measured for
        its height; cut_rows the rows of the whole blob, for the border test):
        (detection, None) or (None, the check it failed)."""
        cam, c = self.cam, self.cfg
        r0, r1 = cut_rows or (v0, v1)
        cut_side = u0 <= 0 or u1 >= cam.width
        cut_top, cut_bottom = r0 <= 0, r1 >= cam.height
        uc = 0.5 * (u0 + u1)
        b_cam, e_top = point_angles(cam, uc, v0, pan, tilt)
        _, e_bottom = point_angles(cam, uc, v1, pan, tilt)
        cp = camera_xyz(cam, pan, tilt)
        span = math.tan(e_top) - math.tan(e_bottom)
        margins = list(margins)
        surface = lm.width / 2 if lm.kind == "beacon" else 0.0  # a beacon is a cylinder; a goal's panel lies on its line
        if cut_side or cut_top or cut_bottom:  # not all in view: a bearing, no distance
            d_cam = None
            if not cut_bottom and e_bottom < 0:  # its base in view: the ground gives a distance to check its width by
                d_h = (cp[2] - lm.base) / math.tan(-e_bottom) + surface if cp[2] > lm.base else None
            else:
                d_h = None
        else:
            if span <= 0:
                return None, "range"
            # similar triangles: horizontal distance from the camera to the surface seen, plus the way to the axis
            d_cam = lm.height / span + surface
            if not c.min_range <= d_cam <= c.max_range:
                return None, "range"
            # the bottom edge where a landmark of this size at this distance has it: the horizon agrees
            e_expected = math.atan2(lm.base - cp[2], d_cam - surface)
            off = abs(e_bottom - e_expected)
            if off > c.horizon:
                return None, "horizon"
            margins.append(1.0 - off / c.horizon)
            if lm.kind == "beacon":
                aspect = ((v1 - v0) / max(u1 - u0, 1)) / (lm.height / lm.width)
                if not 1 / c.beacon_aspect <= aspect <= c.beacon_aspect:
                    return None, "beacon_aspect"
                margins.append(_log_margin(max(aspect, 1 / aspect), c.beacon_aspect))
            d_h = d_cam
        if blob_width is not None and d_h is not None:  # a goal: wide enough for its distance
            expected = cam.focal * lm.width / max(d_h - surface, 1e-3)
            if blob_width < c.goal_min_width * expected:
                return None, "goal_narrow"
        # from the camera to the body origin
        d = d_cam if d_cam is not None else 1.0
        bx, by = cp[0] + d * math.cos(b_cam), cp[1] + d * math.sin(b_cam)
        conf = min(1.0, (v1 - v0) / CONFIDENT_PIXELS)
        if cut_side or cut_top or cut_bottom:
            conf *= 0.5
        if margins:
            conf *= 1.0 - c.margin_confidence * (1.0 - max(0.0, min(margins)))
        return {"landmark": lm.id, "bearing": round(math.atan2(by, bx), 6),
                "distance": None if d_cam is None else round(math.hypot(bx, by), 6), "confidence": round(conf, 4)}, None

    def _find_blobs(self, words, tilt):
        """Blobs of the landmark colours: (blob in full-frame px, the class image of its
        region, the region's (u, v) offset), largest first. `scan = "grid"`: the scan grid
        first (scan_grid), then a closer look at full resolution around the grid blobs
        that can be landmarks, best ranked first, within the per-frame cap. `"full"`:
        every pixel classified once."""
        if self.cfg.scan == "full":
            classes = self.table.segment_words(words[:, :])
            return [(b, classes, (0, 0)) for b in blobs(classes, self.wanted)]
        grid = self.grids.grid(tilt)
        if grid.samples == 0:
            return []
        coarse = blobs(self.table.segment_words(words.grid(grid.rows, grid.col_start, grid.col_step)), self.wanted, min_pixels=1)
        order = self._ranked(coarse, grid)
        skipped = max(len(coarse) - RANKED_POOL, 0)
        h, w = words.shape
        windows, pixels = [], 0  # (class, u0, v0, width, height) px of each closer look
        for k in order:
            c = coarse[k]
            # the blob reaches at most to the samples next to its outermost ones
            u0, u1 = max(int(grid.cols[c.u0]) - grid.col_step + 1, 0), min(int(grid.cols[c.u1 - 1]) + grid.col_step, w)
            v0, v1 = int(grid.row_above[c.v0]), int(grid.row_below[c.v1 - 1])
            area = (u1 - u0) * (v1 - v0)
            if len(windows) >= self.cfg.max_candidates or pixels + area > self.cfg.max_candidate_pixels:
                skipped += 1  # over the frame's cap: counted, never looked at
                continue
            pixels += area
            windows.append((c.cls, u0, v0, u1 - u0, v1 - v0))
        out = []
        if windows:  # every window classified in one pass, each one's blob measured in one more
            classes = self.table.segment_words(np.concatenate([words[v0:v0 + hh, u0:u0 + ww]
                                                               for _, u0, v0, ww, hh in windows], axis=None))
            start = 0
            for cls, u0, v0, ww, hh in windows:
                roi = classes[start:start + ww * hh].reshape(hh, ww)
                b = region_blob(roi, cls, u0, v0)  # the region holds one blob: its statistics, no second labelling
                if b is not None:
                    out.append((b, roi, (u0, v0)))
                start += ww * hh
        self.stats.candidates += len(order)
        self.stats.candidate_pixels += pixels
        if skipped:
            self.stats.capped_frames += 1
            self.stats.candidates_skipped += skipped
        out.sort(key=lambda t: -t[0].pixels)
        return out

    def _ranked(self, coarse, grid):
        """Indices of the grid blobs (largest first, as `blobs` gives them) worth a closer
        look, best first: pairs stacked in a beacon's colour order where the beacon's height
        puts them (`_where_a_beacon_can_be`), largest pairs first; then those of a goal colour,
        largest first. Others cannot be a landmark and are not looked at. Only the RANKED_POOL
        largest are ranked (the rest are counted as skipped)."""
        pool = coarse[:RANKED_POOL]
        pairs = self._pairs_arrays(pool) if len(pool) > RANKED_BY_LOOPS else self._pairs_loops(pool)
        ranked = [k for i, j in pairs if self._where_a_beacon_can_be(pool[i], pool[j], grid) for k in (i, j)]
        ranked += [k for k, b in enumerate(pool) if b.cls in self.goals]
        return list(dict.fromkeys(ranked))  # each once, at its best rank

    def _pairs_loops(self, pool):
        """The grid blobs (i, j) stacked in a beacon's colour order (`_stacked`), largest pairs first."""
        pairs = sorted((-(t.pixels + b.pixels), i, j) for i, t in enumerate(pool) for j, b in enumerate(pool)
                       if (t.cls, b.cls) in self.beacons and _stacked(t, b))
        return [(i, j) for _, i, j in pairs]

    def _pairs_arrays(self, pool):
        """`_pairs_loops` vectorized, for a cluttered frame's many grid blobs."""
        n = len(pool)
        cls, u0, u1, v0, v1, px, _, _ = np.fromiter(chain.from_iterable(pool), float, 8 * n).reshape(n, 8).T
        pair = self._pair_classes[cls.astype(np.intp)[:, None], cls.astype(np.intp)]  # [i, j]: i over j a beacon's
        pair &= (np.abs(v0 - v1[:, None]) <= 1) & (v0[:, None] < v0)  # j's first row by i's last, below its first
        pair &= np.minimum(u1[:, None], u1) - np.maximum(u0[:, None], u0) >= 1  # sharing a column
        top, bottom = np.nonzero(pair)
        if not top.size:
            return []
        by_size = np.argsort(-(px[top] + px[bottom]), kind="stable")
        return list(zip(top[by_size].tolist(), bottom[by_size].tolist()))

    def _where_a_beacon_can_be(self, top, bottom, grid):
        """Whether a pair of grid blobs can be its beacon as seen by the grid: the `horizon`
        check of `_detection` on the grid's rows. Between samples the top edge's elevation
        tangent tau and the bottom edge's beta are known to a range; a beacon with its
        coloured part from `lo` to `lo + H` m (lo relative to the camera) at distance d has
        beta = lo / d and tau - beta = H / d, so beta - lo (tau - beta) / H = 0. The pair can be
        it when that residual, at its extremes over the ranges, can come within tan(horizon)."""
        lm = self.beacons[(top.cls, bottom.cls)]
        a = (lm.base - grid.camera_height) / lm.height
        rt = grid.row_tan
        tau = (rt[grid.rows[top.v0]], rt[grid.row_above[top.v0]])  # the top edge lies between these row edges
        last = bottom.v1 - 1
        beta = (rt[grid.row_below[last]], rt[grid.rows[last] + 1])
        residuals = [(1 + a) * b - a * t for t in tau for b in beta]
        tol = self._horizon_tan
        return min(residuals) <= tol and max(residuals) >= -tol


def _stacked(top, bottom):
    """Grid blobs (grid rows and columns) that can be a beacon's two bands: `bottom`'s first
    row at most one grid row from `top`'s last, below its first, sharing a column."""
    gap = bottom.v0 - top.v1
    return -1 <= gap <= 1 and top.v0 < bottom.v0 and min(top.u1, bottom.u1) - max(top.u0, bottom.u0) >= 1


def _above(top, bottom):
    """`top` above `bottom` with overlapping columns: a candidate beacon's two bands."""
    if top.cv >= bottom.cv or bottom.v0 - top.v1 < -2:
        return False
    overlap = min(top.u1, bottom.u1) - max(top.u0, bottom.u0)
    return overlap >= 0.5 * min(top.width, bottom.width)


def _log_margin(ratio, limit):
    """How far inside a factor limit a ratio >= 1 is: 1 at 1, 0 at the limit."""
    return 1.0 - math.log(max(ratio, 1.0)) / math.log(limit) if limit > 1 else 1.0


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


def default_vision(field, table_path=None, cam=CameraModel(), cfg=VisionConfig()):
    """Vision with a colour table file (default: the simulator's, shipped in onboard/data/configs/)."""
    from onboard.vision.colour_table import load_colour_table

    return Vision(field, load_colour_table(table_path or SIM_COLOUR_TABLE), cam, cfg)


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

    def counters(self) -> dict:
        """`vision_rejected_<check>`: look-alikes vision refused; `vision_capped_frames` and
        `vision_candidates_skipped`: frames with more candidates than the per-frame cap lets
        vision look at, and the candidates left (the lowest ranked); once it has run."""
        if self._vision is None:
            return {}
        st = self._vision.stats
        return {**{f"vision_rejected_{k}": v for k, v in self._vision.rejected.items()},
                "vision_capped_frames": st.capped_frames, "vision_candidates_skipped": st.candidates_skipped}

    def warnings(self) -> list:
        """What makes some landmarks unseeable with this vision's table (one line each)."""
        return list(self._vision.warnings) if self._vision is not None else []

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
