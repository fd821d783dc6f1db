"""The laser side (issue 7, first part): exact distance transform, maps in
map_server form, the likelihood field and the marker correction."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.resources import shipped_path
from onboard.laser.distance_transform import distance_transform
from onboard.errors import ConfigError
from onboard.laser.map_files import read_map_image
from onboard.laser.occupancy_map import load_map
from onboard.laser.scan_model import ScanModelConfig, scan_log_likelihood, select_beams

CORRIDOR = shipped_path("maps", "corridor.yaml")


@given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 2**31 - 1))
@settings(max_examples=100)
def test_distance_transform_is_exact(h, w, seed):
    grid = np.random.default_rng(seed).random((h, w)) < 0.15
    got = distance_transform(grid)
    pts = np.argwhere(grid)
    if len(pts) == 0:
        assert np.all(np.isinf(got))
        return
    rr, cc = np.mgrid[0:h, 0:w]
    brute = np.sqrt(((rr[..., None] - pts[:, 0]) ** 2 + (cc[..., None] - pts[:, 1]) ** 2).min(axis=2))
    np.testing.assert_allclose(got, brute)


def test_corridor_map_and_its_cache(tmp_path):
    import shutil

    for name in ("corridor.yaml", "corridor.pgm"):
        shutil.copy(CORRIDOR.parent / name, tmp_path / name)
    m = load_map(tmp_path / "corridor.yaml")
    assert m.obstacle.shape == (60, 260) and m.resolution == 0.05 and len(m.markers) == 3
    r, c, inside = m.cells(6.0, 1.0)
    assert inside and m.obstacle_distance[r, c] == pytest.approx(1.0, abs=0.06)  # mid-corridor: a metre to a wall
    assert m.marker_distance[m.cells(6.0, 0.2)[:2]] == pytest.approx(0.2, abs=0.06)
    assert (tmp_path / "corridor.yaml.fields.npz").exists()
    again = load_map(tmp_path / "corridor.yaml")  # from the cache
    np.testing.assert_array_equal(again.obstacle_distance, m.obstacle_distance)


def test_bad_maps_are_one_line_errors(tmp_path):
    (tmp_path / "a.yaml").write_text("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(ConfigError, match="cannot read"):
        load_map(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text("image: b.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
    with pytest.raises(ConfigError, match="resolution"):
        load_map(tmp_path / "b.yaml")
    (tmp_path / "c.pgm").write_bytes(b"P5\n4 4\n255\n\x00\x00")
    with pytest.raises(ConfigError, match="shorter"):
        read_map_image(tmp_path / "c.pgm")
    (tmp_path / "d.pgm").write_bytes(b"P6\n4 4\n255\n" + bytes(48))
    with pytest.raises(ConfigError, match=r"unsupported map image format \(PPM \(colour\)\)"):
        read_map_image(tmp_path / "d.pgm")


def _scan(m, pose, angles, max_range=30.0):
    """A noise-free scan from `pose` by marching the rays through the map (test helper)."""
    ranges, refl = [], []
    for a in angles:
        th = pose[2] + a
        for d in np.arange(0.02, max_range, 0.01):
            x, y = pose[0] + d * math.cos(th), pose[1] + d * math.sin(th)
            r, c, inside = m.cells(x, y)
            if not inside or m.obstacle[r, c]:
                ranges.append(d)
                refl.append(bool(inside and m.marker_distance[r, c] < 0.08))
                break
        else:
            ranges.append(max_range)
            refl.append(False)
    return np.array(ranges), np.array(refl)


@pytest.mark.parametrize("combination, peak", [("product", 5.0), ("mixture", 2.0)])
def test_likelihood_peaks_at_the_true_pose_and_markers_tell_where_along(combination, peak):
    m = load_map(CORRIDOR, cache=False)
    angles = np.radians(np.arange(-135, 135.5, 4.5))
    truth = (6.0, 0.8, 0.0)  # beside the marker at (6, 0)
    ranges, refl = _scan(m, truth, angles, max_range=5.0)  # the corridor's ends, 6 m away, out of range
    assert refl.any()
    xs = np.arange(1.0, 11.0, 0.05)
    poses = np.stack([xs, np.full_like(xs, 0.8), np.zeros_like(xs)])
    plain_cfg = ScanModelConfig(use_markers=False, max_range=5.0)
    marked_cfg = ScanModelConfig(max_range=5.0, combination=combination)
    plain = scan_log_likelihood(poses, select_beams(angles, ranges, refl, plain_cfg), m, plain_cfg)
    marked = scan_log_likelihood(poses, select_beams(angles, ranges, refl, marked_cfg), m, marked_cfg)
    # without markers the corridor is featureless along x while its ends are out of range: a plateau
    assert np.ptp(plain[(xs > 5.2) & (xs < 6.8)]) < 1.0
    # with them the best pose is within 10 cm of the truth along the corridor
    assert abs(xs[np.argmax(marked)] - 6.0) < 0.1
    assert marked.max() - np.median(marked) > peak


def test_simulated_scanner_sees_walls_markers_and_people():
    from hal.sim.scanner_sim import ScannerConfig, SimScanner, beam_angles

    m = load_map(CORRIDOR, cache=False)
    scan = SimScanner(m, ScannerConfig(range_sigma=0.0), seed=1).scan((6.0, 1.0, 0.0), 0.0)
    r, refl = np.array(scan["ranges"]), np.array(scan["reflector"], bool)
    a = beam_angles(ScannerConfig())
    left, right = np.argmin(np.abs(a - np.pi / 2)), np.argmin(np.abs(a + np.pi / 2))
    assert r[left] == pytest.approx(1.0, abs=0.06) and r[right] == pytest.approx(1.0, abs=0.06)  # within a cell
    assert refl[right] and not refl[left]  # the marker at (6, 0) is on the right-hand wall
    assert r[np.argmin(np.abs(a))] == pytest.approx(6.0, abs=0.06)  # the corridor's far end
    crowded = SimScanner(m, ScannerConfig(range_sigma=0.0, people=5), seed=2).scan((6.0, 1.0, 0.0), 0.0)
    assert np.all(np.array(crowded["ranges"]) <= r + 1e-9)  # people only ever shorten beams
    # the model agrees with the simulated scan: the true pose beats a shifted one
    cfg = ScanModelConfig()
    poses = np.array([[6.0, 6.4], [1.0, 1.0], [0.0, 0.0]])
    ll = scan_log_likelihood(poses, select_beams(a, r, refl, cfg), m, cfg)
    assert ll[0] > ll[1]


def test_a_marker_rescues_a_wrong_initial_estimate():
    """Case 3 at the paper's 10000 particles: starting 2 m from the truth, the filter
    converges with markers in at least 9 of 10 runs, without in at most 1. (At 2000
    particles it is 18 of 20 runs: a cloud locks onto the pose 1.5 m back, where
    the marker at 7.5 m looks like the one at 6 m.)"""
    from tools.experiments.marker_experiments import CorridorSetup, run_kidnap
    from hal.sim.corridor_sim import CorridorSimConfig
    from onboard.laser.config import ScanFilterConfig

    setup = CorridorSetup(str(CORRIDOR), CorridorSimConfig(), ScanFilterConfig(model=ScanModelConfig(max_range=4.0)))
    assert sum(run_kidnap(setup, True, seed)["converged"] for seed in range(10)) >= 9
    assert sum(run_kidnap(setup, False, seed)["converged"] for seed in range(10)) <= 1
