"""Triangulation round trips and the sensor-resetting count."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from onboard.angles import wrap_angle
from onboard.landmarks.config import ReseedConfig
from onboard.landmarks.distance_correction import IDENTITY as IDENTITY_CAL
from onboard.landmarks.field import load_field
from onboard.landmarks.reseeding import poses_from_range_bearing, poses_from_three_bearings, poses_from_two_ranges, triangulate
from onboard.filter.particle_filter import reseed_count

XY = load_field().xy
poses = st.tuples(st.floats(-2.1, 2.1), st.floats(-1.4, 1.4), st.floats(-math.pi, math.pi))


def view(pose, idx):
    x, y, th = pose
    lm = XY[list(idx)]
    return lm, wrap_angle(np.arctan2(lm[:, 1] - y, lm[:, 0] - x) - th), np.hypot(lm[:, 0] - x, lm[:, 1] - y)


def close(got, pose, tol=1e-6):
    x, y, th = (float(np.asarray(v).ravel()[0]) for v in got)
    assert math.hypot(x - pose[0], y - pose[1]) < tol
    assert abs(wrap_angle(th - pose[2])) < tol


@given(poses, st.sampled_from([(0, 1), (0, 4), (2, 5), (3, 1), (4, 5)]))
def test_two_ranges_round_trip(pose, pair):
    lm, b, d = view(pose, pair)
    # skip poses almost on the line through the two landmarks (the two solutions merge)
    ex, ey = lm[1] - lm[0]
    cross = ex * (pose[1] - lm[0, 1]) - ey * (pose[0] - lm[0, 0])
    assume(abs(cross) / math.hypot(ex, ey) > 0.05)
    close(poses_from_two_ranges(lm[0], lm[1], d[0], b[0], d[1], b[1]), pose)


@settings(max_examples=200)
@given(poses, st.sampled_from([(0, 1, 4), (0, 2, 5), (1, 3, 4), (0, 3, 5), (2, 3, 4)]))
def test_three_bearings_round_trip(pose, triple):
    lm, b, _ = view(pose, triple)
    # near the circle through the three landmarks the problem is ill-conditioned:
    # only require the answer where the geometry pins it down
    sep = np.abs(np.sin(np.diff(np.r_[b, b[0]])))
    assume(sep.min() > 0.2)
    close(poses_from_three_bearings(lm[0], lm[1], lm[2], b[0], b[1], b[2]), pose, tol=1e-4)


@given(poses)
def test_range_bearing_circle_contains_the_pose(pose):
    lm, b, d = view(pose, (0,))
    phi = math.atan2(pose[1] - lm[0, 1], pose[0] - lm[0, 0])
    close(poses_from_range_bearing(lm[0, 0], lm[0, 1], d[0], b[0], phi), pose)


def test_triangulate_picks_methods_and_spreads_by_noise():
    rng = np.random.default_rng(0)
    pose = (0.3, -0.2, 0.4)
    cfg = ReseedConfig()
    lm, b, d = view(pose, (0, 1, 4))
    c = triangulate(lm, b, d, 200, rng, cfg)
    assert c.shape == (3, 200)
    err = np.hypot(c[0] - pose[0], c[1] - pose[1])
    assert 0.005 < np.median(err) < 0.5  # ~10 % of the 2-3 m ranges, plus 4 deg bearings
    # one ranged landmark: a circle of radius d around it
    c = triangulate(lm[:1], b[:1], d[:1], 100, rng, ReseedConfig(bearing_sigma=0, distance_sigma=0))
    np.testing.assert_allclose(np.hypot(c[0] - lm[0, 0], c[1] - lm[0, 1]), d[0])
    # a single bearing gives nothing to triangulate
    assert triangulate(lm[:1], b[:1], np.array([np.nan]), 100, rng, cfg).shape == (3, 0)


def test_reseed_count_follows_the_fit():
    cfg = ReseedConfig(fit_threshold=0.5, min_fraction=0.0, max_fraction=0.2)
    assert reseed_count(0.6, 1000, cfg) == 0
    assert reseed_count(0.5, 1000, cfg) == 0
    assert reseed_count(0.25, 1000, cfg) == 100
    assert reseed_count(0.0, 1000, cfg) == 200
    assert reseed_count(0.0, 1000, ReseedConfig(enabled=False)) == 0
    assert reseed_count(float("nan"), 1000, cfg) == 0
    # a floor of a few per frame however good the fit, the fit's share above it
    floor = ReseedConfig(fit_threshold=0.5, min_fraction=0.01, max_fraction=0.2)
    assert reseed_count(0.9, 1000, floor) == 10
    assert reseed_count(float("nan"), 1000, floor) == 10
    assert reseed_count(0.25, 1000, floor) == 100
    assert reseed_count(0.0, 1000, ReseedConfig(enabled=False, min_fraction=0.5)) == 0


def _reseeded_after_one_frame(field, calibration, condition, distances, landmarks):
    """Particles reseeded by one frame that sees `landmarks` (indices) from a known pose."""
    import dataclasses

    from onboard.landmarks.config import FilterConfig, apply_condition
    from onboard.landmarks.localizer import Localizer

    cfg = apply_condition(FilterConfig(), condition)
    cfg = dataclasses.replace(cfg, reseed=dataclasses.replace(cfg.reseed, distances=distances, single_landmark=False,
                                                              min_every=1, min_fraction=0.01))
    loc = Localizer(field, cfg, calibration, seed=1)
    lm, b, d = view((0.0, 0.0, 0.0), landmarks)
    loc.landmarks(0.0, [{"landmark": field.landmarks[i].id, "bearing": float(bi), "distance": float(di),
                         "confidence": 1.0} for i, bi, di in zip(landmarks, b, d)])
    return loc.stats.reseeded


def test_reseeding_uses_distances_only_once_corrected(field, calibration):
    """distances = "corrected" (the paper's conditions): raw distances do not triangulate;
    two ranged landmarks then give nothing, three bearings still do."""
    two = (0, 4)  # a beacon and the goal at the same end
    assert _reseeded_after_one_frame(field, calibration, "none", "always", two) > 0
    assert _reseeded_after_one_frame(field, calibration, "none", "corrected", two) == 0
    assert _reseeded_after_one_frame(field, calibration, "fa", "corrected", two) > 0
    assert _reseeded_after_one_frame(field, IDENTITY_CAL, "fa", "corrected", two) == 0  # nothing to correct with
    assert _reseeded_after_one_frame(field, calibration, "none", "corrected", (0, 1, 4)) > 0


def test_reseed_distances_setting_is_validated():
    import pytest

    with pytest.raises(ValueError, match="distances must be one of always, corrected"):
        ReseedConfig(distances="sometimes").validate()


@settings(max_examples=200, deadline=None)
@given(st.floats(1e-300, 1.0, exclude_max=True))
def test_the_agreement_quantile_is_the_normal_distributions(p):
    from statistics import NormalDist

    from onboard.filter.particle_filter import normal_quantile

    assume(0.0 < p < 1.0)
    z = normal_quantile(p)
    assert math.isfinite(z)
    assert z == pytest.approx(NormalDist().inv_cdf(p), rel=1e-12, abs=1e-12)
