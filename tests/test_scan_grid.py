"""The scan grid (onboard/vision/scan_grid.py) and vision's per-frame cap: the grid
catches every landmark the field can show, wherever the geometry puts it; its size
follows the head's pose; a cluttered frame's work is bounded, and what the cap leaves
is counted."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from hal.sim.render import Renderer, sim_colour_table
from onboard.vision.camera import CameraModel, project
from onboard.vision.colour_table import PixelWords
from onboard.vision.config import VisionConfig
from onboard.vision.detector import CameraReader, Vision
from onboard.vision.scan_grid import GridCache, farthest_sighting, make_grid, shapes_of

CAM = CameraModel()


def _box(lm, d, bearing, pan, tilt, z0, z1):
    """Image box (u0, u1, v0, v1) px of a landmark's part from z0 to z1 m high, `d` m ahead
    at `bearing` from the body, seen face on (its width across the line of sight)."""
    x, y = d * math.cos(bearing), d * math.sin(bearing)
    px, py = -math.sin(bearing), math.cos(bearing)
    w = lm.width / 2
    pts = np.array([[x + px * s * w, y + py * s * w, z] for s in (-1, 1) for z in (z0, z1)]).T
    u, v, depth = project(CAM, pts, pan, tilt)
    if np.any(depth <= 0):
        return None
    return u.min(), u.max(), v.min(), v.max()


@settings(max_examples=300, deadline=None)
@given(k=st.integers(0, 5), frac=st.floats(0.0, 1.0), bearing=st.floats(-0.45, 0.45), tilt=st.floats(-0.3, 0.4))
def test_the_grid_crosses_every_band_of_every_landmark_in_view(field, k, frac, bearing, tilt):
    """A landmark fully in view, at any distance the field allows, has a sampled column
    across its width and a sampled row through each of its colour bands."""
    lm = field.landmarks[k % len(field.landmarks)]
    far = farthest_sighting(field)
    d = 0.3 + frac * (far - 0.3)
    cfg = VisionConfig()
    grid = make_grid(CAM, shapes_of(field), tilt, cfg.min_range, far, cfg.scan_margin, cfg.scan_hits,
                     cfg.scan_max_step)
    bands = len(lm.colors)
    for b in range(bands):
        z0 = lm.base + lm.height * b / bands
        box = _box(lm, d, bearing, 0.0, tilt, z0, z0 + lm.height / bands)
        assume(box is not None)
        u0, u1, v0, v1 = box
        assume(u0 > 0 and u1 < CAM.width and v0 > 0 and v1 < CAM.height - 1)
        assert np.any((grid.cols + 0.5 > u0) & (grid.cols + 0.5 < u1)), (lm.id, d, tilt, box, grid.col_step)
        assert np.any((grid.rows + 0.5 > v0) & (grid.rows + 0.5 < v1)), (lm.id, d, tilt, box, grid.rows)


def test_the_grid_follows_the_head_and_is_sparse():
    """Level head: under a tenth of the frame's pixels, densest at the horizon. Tilted down
    so that the horizon leaves the image, only near (big) landmarks can be seen: sparser."""
    from onboard.landmarks.field import load_field

    field = load_field()
    cfg = VisionConfig()
    cache = GridCache(CAM, field, cfg.min_range, farthest_sighting(field), cfg.scan_margin, cfg.scan_hits,
                      cfg.scan_max_step)
    level, down = cache.grid(0.0), cache.grid(0.7)
    assert level.samples < 0.1 * CAM.width * CAM.height
    assert down.samples < level.samples / 4 and down.col_step > level.col_step
    horizon = CAM.height / 2
    near_h = np.abs(level.rows + 0.5 - horizon) < 10
    steps = level.row_below - level.rows  # px from each sampled row to the next
    assert steps[near_h].max() < steps[~near_h].max()
    assert cache.grid(0.0 + 1e-4) is level  # kept per tilt quantum


def _pairs_frame(n, size=8):
    """A grey frame (no field green) with `n` pink-over-yellow pairs of `size` px bands, 5 px
    wide, the first one twice as big and 16 px wide, each where a beacon of its size stands
    with the head level (its bottom edge at the horizon + 0.9 x its band, as the paper's
    beacon, 0.1 m up a 0.19 m high camera, has it): clutter in a beacon's colours."""
    frame = np.zeros((CAM.height, CAM.width, 3), np.uint8)
    frame[...] = (90, 128, 128)
    pink, yellow = (150, 160, 200), (190, 50, 160)
    spots = [(0, 16, 2 * size)] + [(20 + 8 * i, 5, size) for i in range(n - 1)]
    for u, w, s in spots:
        bottom = int(round(CAM.height / 2 + 0.9 * s))
        frame[bottom - 2 * s:bottom - s, u:u + w] = pink
        frame[bottom - s:bottom, u:u + w] = yellow
    return frame


def test_the_cap_bounds_a_cluttered_frames_work_and_counts_what_it_left(field):
    table = sim_colour_table()
    seg = table.segment(_pairs_frame(1))
    assert {table.classes[c] for c in np.unique(seg)} >= {"pink", "yellow"}  # the colours are the beacons'
    cfg = VisionConfig(max_candidates=6)
    vision = Vision(field, table, CAM, cfg)
    vision.observe(_pairs_frame(21), 0.0, 0.0)
    st_ = vision.stats
    assert st_.capped_frames == 1 and st_.candidates_skipped == st_.candidates - 6 > 0
    assert st_.candidate_pixels <= cfg.max_candidate_pixels
    few = Vision(field, table, CAM, cfg)
    few.observe(_pairs_frame(2), 0.0, 0.0)
    assert few.stats.capped_frames == 0 and few.stats.candidates == 4
    reader = CameraReader(field, vision)
    assert reader.counters()["vision_capped_frames"] == 1
    assert reader.counters()["vision_candidates_skipped"] == st_.candidates_skipped


def test_the_largest_pair_is_looked_at_first(field):
    """Pairs are ranked by size: with room for one pair only, the big one is the one measured."""
    vision = Vision(field, sim_colour_table(), CAM, VisionConfig(max_candidates=2))
    regions = vision._find_blobs(PixelWords(_pairs_frame(10)), 0.0)
    assert len(regions) == 2 and all(b.width >= 15 for b, _, _ in regions)


def test_pairs_where_no_beacon_can_be_are_not_looked_at(field):
    """The same pairs moved 30 px up, where a beacon of their size cannot stand: only their
    yellow bands (a goal's colour) are candidates, no pink one."""
    vision = Vision(field, sim_colour_table(), CAM)
    vision._find_blobs(PixelWords(_pairs_frame(6)), 0.0)
    assert vision.stats.candidates == 12
    vision._find_blobs(PixelWords(np.roll(_pairs_frame(6), -30, axis=0)), 0.0)
    assert vision.stats.candidates == 12 + 6


def test_grid_and_full_frame_agree_on_rendered_frames(field):
    """The grid finds what classifying every pixel finds, at every range the field has."""
    renderer = Renderer(field, CAM)
    rng = np.random.default_rng(11)
    grid, full = Vision(field, sim_colour_table(), CAM), Vision(field, sim_colour_table(), CAM, VisionConfig(scan="full"))
    x0, x1, y0, y1 = field.carpet
    same = n = 0
    for _ in range(200):
        pose = (rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-math.pi, math.pi))
        pan = rng.uniform(-1.3, 1.3)
        frame = renderer.frame(pose, pan, 0.0, rng)
        a = {o["landmark"] for o in grid.observe(frame, pan, 0.0)}
        b = {o["landmark"] for o in full.observe(frame, pan, 0.0)}
        same += a == b
        n += bool(b)
    assert n > 80 and same >= 198


@pytest.mark.parametrize("bad", [{"scan": "every"}, {"scan_hits": 0.0}, {"scan_margin": -0.1}, {"max_candidates": -1}])
def test_scan_settings_are_validated(bad):
    with pytest.raises(ValueError):
        VisionConfig(**bad).validate()


_VISION = {}


def _sim_vision(field):
    if "v" not in _VISION:
        _VISION["v"] = Vision(field, sim_colour_table(), CAM)
    return _VISION["v"]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 12), st.integers(1, 4), st.integers(0, 8),
                          st.integers(1, 3), st.integers(1, 40)), min_size=1, max_size=14))
def test_the_two_rankings_agree(field, specs):
    """Few grid blobs are paired in Python, many with arrays: the same pairs in the same order."""
    from onboard.vision.blobs import Blob

    vision = _sim_vision(field)
    colours = sorted({c for pair in vision.beacons for c in pair} | set(vision.goals))
    pool = sorted((Blob(colours[c % len(colours)], u, u + w, v, v + h, px, 0.0, 0.0) for c, u, w, v, h, px in specs),
                  key=lambda b: -b.pixels)
    assert vision._pairs_loops(pool) == vision._pairs_arrays(pool)


def test_bench_vision_reports_reach_and_the_caps_cost(capsys):
    """`bench --vision`'s last two tables, on a few frames: they run and print every row."""
    from tools.commands.bench import CLUTTER_PAIRS, print_cap_cost, print_reach

    print_reach(30)
    print_cap_cost(3)
    out = capsys.readouterr().out
    assert "landmarks wholly in view detected, by range" in out and "false detections" in out
    assert all(f"  {k} pairs: " in out for k in CLUTTER_PAIRS)
