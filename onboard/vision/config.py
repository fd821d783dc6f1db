"""What vision accepts as a landmark: the [vision] table of a robot config.

Real frames hold things of the landmarks' colours that are not landmarks (a pink
ball, a blue box, an orange cone). Each check below is one named threshold; a
candidate that fails one is not reported and is counted under that name
(`vision_rejected_<name>` in stats), and a detection's confidence falls with the
smallest margin it passed by (`margin_confidence`).
"""

import math
from dataclasses import dataclass

from onboard.tomlconf import check_positive


@dataclass(frozen=True)
class VisionConfig:
    band_width_ratio: float = 2.5  # a beacon's two bands: the wider at most this times the narrower
    band_gap: float = 0.25  # and at most this share of a band's height apart (plus 2 px)
    band_height_ratio: float = 2.0  # the taller band at most this times the shorter (they are equal on the beacon)
    band_fill: float = 0.5  # each band's blob fills at least this share of its bounding box
    band_offset: float = 0.3  # the bands' centre columns at most this share of their width apart (plus 1 px)
    beacon_aspect: float = 2.0  # a beacon's height / width within this factor of the real one's (either way)
    goal_aspect: float = 2.0  # a goal's width / height at most this times the real one's (foreshortening narrows it)
    goal_min_width: float = 0.25  # a goal at least this share of its expected width (px) at its distance
    goal_green_below: float = 0.3  # share of the pixels just under a goal's bottom edge that must be field green
    green_rows: int = 4  # px under a goal's bottom edge looked at
    green: str = "green"  # the field's colour class
    horizon: float = math.radians(8.0)  # rad: the bottom edge's elevation against the one its size-distance predicts
    min_range: float = 0.1  # m: raw distances outside are not landmarks
    max_range: float = 12.0
    margin_confidence: float = 0.5  # confidence x (1 - this x (1 - the smallest margin)), margins in 0..1
    # Where vision looks (onboard/vision/scan_grid.py): a sparse grid first, set from the head's tilt, then a
    # closer look around what it crossed, within a per-frame cap; "full" classifies every pixel (calibration, debugging).
    scan: str = "grid"
    scan_hits: float = 1.0  # grid samples across the smallest landmark at the farthest it can be at each row
    scan_margin: float = math.radians(4.0)  # rad: the horizon's give for the body's pitch and roll while walking
    scan_max_step: int = 16  # px: the grid is never sparser than this
    scan_range: float = 0.0  # m: the farthest a landmark is looked for; 0: the field's farthest (carpet corner to landmark)
    max_candidates: int = 8  # grid blobs looked at closely per frame, best ranked first; the rest counted, not looked at
    max_candidate_pixels: int = 16000  # px: and at most this many classified in those looks (a goal filling the frame)

    def validate(self):
        check_positive(self, "band_width_ratio", "band_height_ratio", "band_fill", "band_offset", "beacon_aspect", "goal_aspect", "goal_min_width", "horizon",
                       "min_range", "max_range")
        if self.band_width_ratio < 1 or self.beacon_aspect < 1 or self.goal_aspect < 1:
            raise ValueError("band_width_ratio, beacon_aspect and goal_aspect are factors >= 1")
        if not 0 <= self.goal_green_below <= 1 or not 0 <= self.margin_confidence <= 1 or self.band_gap < 0:
            raise ValueError("goal_green_below and margin_confidence must be in 0..1, band_gap >= 0")
        if self.green_rows < 1 or self.max_range <= self.min_range:
            raise ValueError("green_rows must be >= 1 and max_range > min_range")
        if self.scan not in SCANS:
            raise ValueError(f"scan must be one of {', '.join(SCANS)}, got {self.scan!r}")
        if not self.scan_hits > 0 or self.scan_max_step < 1 or not 0 <= self.scan_margin < math.pi / 4 \
                or self.scan_range < 0:
            raise ValueError("scan_hits must be > 0, scan_max_step >= 1, scan_margin in 0..pi/4 rad, scan_range >= 0")
        if self.max_candidates < 0 or self.max_candidate_pixels < 0:
            raise ValueError("max_candidates and max_candidate_pixels must be >= 0")


SCANS = ("grid", "full")  # where vision looks: the scan grid, or every pixel
REASONS = ("band_widths", "band_heights", "band_fill", "band_offset", "band_gap", "beacon_aspect", "goal_aspect", "goal_narrow", "goal_not_on_green",
           "goal_bottom_unseen", "goal_cut_at_side", "horizon", "range")  # the names rejections are counted by
