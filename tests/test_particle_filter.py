"""Eq. 6 (capped step), eq. 3 (resampling), estimates; invariants under extreme inputs."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from onboard.filter.config import EstimateConfig, MotionNoise
from onboard.filter.estimate import best_cluster_estimate, weighted_estimate
from onboard.filter.motion_model import motion_sigmas, sample_motion
from onboard.filter.particle_filter import ParticleFilter, capped_step, low_variance_resample

CARPET = (-2.5, 2.5, -1.75, 1.75)


def test_eq6_hand_values():
    old = np.array([0.5, 0.5, 0.5, 0.5])
    new = np.array([0.9, 0.55, 0.46, 0.1])
    np.testing.assert_allclose(capped_step(old, new), [0.6, 0.55, 0.46, 0.45])
    np.testing.assert_allclose(capped_step(old, new, up=0.2, down=0.3), [0.7, 0.55, 0.46, 0.2])


def test_eq3_expected_copies_within_one():
    rng = np.random.default_rng(0)
    w = np.array([0.1, 0.0, 0.6, 0.3, 0.0, 1.0])
    expected = len(w) * w / w.sum()
    for _ in range(50):
        counts = np.bincount(low_variance_resample(w, rng), minlength=len(w))
        assert counts.sum() == len(w)
        assert np.all(np.abs(counts - expected) < 1.0)
    # the mean number of copies converges to eq. 3
    mean = np.mean([np.bincount(low_variance_resample(w, rng), minlength=len(w)) for _ in range(4000)], axis=0)
    np.testing.assert_allclose(mean, expected, atol=0.03)


def test_resampling_degenerate_weights_keep_the_set():
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(low_variance_resample(np.zeros(5), rng), np.arange(5))
    np.testing.assert_array_equal(low_variance_resample(np.array([1.0, np.nan, 1.0]), rng), np.arange(3))


weights = arrays(float, st.integers(1, 300), elements=st.floats(0, 1e300, allow_nan=False))


@given(weights)
def test_resample_indices_valid_for_any_weights(w):
    idx = low_variance_resample(w, np.random.default_rng(1))
    assert len(idx) == len(w) and idx.min() >= 0 and idx.max() < len(w)
    if w.sum() > 0 and np.isfinite(w.sum()):
        assert np.all(w[idx] > 0)


@settings(max_examples=60)
@given(arrays(float, 50, elements=st.floats(0, 1)), arrays(float, 50, elements=st.floats(0, 1e300, allow_nan=False)))
def test_probabilities_stay_finite_and_in_range(old, sensor):
    new = capped_step(old, np.minimum(sensor, 1.0))
    assert np.all(np.isfinite(new)) and np.all(new >= -0.05) and np.all(new <= 1.0)


def test_motion_without_noise_composes_exactly():
    noise = MotionNoise(0, 0, 0, 0, 0, 0)
    pose = np.array([[1.0], [2.0], [math.pi / 2]])
    sample_motion(pose, 0.5, 0.0, 0.0, 0.1, noise, np.random.default_rng(0))
    np.testing.assert_allclose(pose[:, 0], [1.0, 2.5, math.pi / 2], atol=1e-12)
    sample_motion(pose, 0.0, 0.2, math.pi, 0.1, noise, np.random.default_rng(0))
    # composed at the mid-point heading pi: "left" then points to -y
    np.testing.assert_allclose(pose[:, 0], [1.0, 2.3, -math.pi / 2], atol=1e-12)


def test_motion_noise_grows_with_translation_and_rotation():
    n = MotionNoise()
    st0, sr0 = motion_sigmas(0.0, 0.0, 0.0, 0.0, n)
    assert st0 == 0.0 and sr0 == 0.0
    st1, sr1 = motion_sigmas(0.1, 0.0, 0.0, 0.0, n)
    st2, sr2 = motion_sigmas(0.2, 0.0, 0.3, 0.0, n)
    assert st2 > st1 > 0 and sr2 > sr1 > 0
    rng = np.random.default_rng(3)
    pose = np.zeros((3, 20000))
    sample_motion(pose, 0.1, 0.0, 0.0, 0.0, n, rng)
    assert math.isclose(pose[0].std(), st1, rel_tol=0.05)


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(0, 1e3))
@settings(max_examples=60)
def test_motion_keeps_particles_finite_on_carpet(dx, dy, dth, dt):
    pf = ParticleFilter(64, np.random.default_rng(0), CARPET)
    pf.reset_uniform()
    pf.predict(dx, dy, dth, dt, MotionNoise())
    assert np.all(np.isfinite(pf.pose))
    assert np.all(pf.pose[2] >= -math.pi) and np.all(pf.pose[2] <= math.pi)
    assert pf.pose[0].min() >= -2.5 and pf.pose[0].max() <= 2.5


def test_weighted_estimate_circular_mean_and_covariance():
    pose = np.array([[0.0, 2.0], [1.0, 1.0], [math.pi - 0.1, -math.pi + 0.1]])
    mean, cov = weighted_estimate(pose, np.array([1.0, 1.0]))
    assert math.isclose(mean[0], 1.0) and math.isclose(mean[1], 1.0)
    assert math.isclose(abs(mean[2]), math.pi, abs_tol=1e-9)
    assert math.isclose(cov[0, 0], 1.0) and math.isclose(cov[2, 2], 0.01, rel_tol=1e-6)
    assert math.isclose(cov[1, 1], 0.0, abs_tol=1e-12)


def test_best_cluster_reports_one_side_of_a_split_cloud():
    rng = np.random.default_rng(0)
    a = np.vstack([rng.normal(-1.5, 0.05, 300), rng.normal(0.5, 0.05, 300), rng.normal(0.0, 0.05, 300)])
    b = np.vstack([rng.normal(1.5, 0.05, 200), rng.normal(-0.5, 0.05, 200), rng.normal(2.0, 0.05, 200)])
    pose = np.hstack([a, b])
    p = np.full(500, 0.8)
    est = best_cluster_estimate(pose, p, CARPET, EstimateConfig())
    assert abs(est.x + 1.5) < 0.05 and abs(est.y - 0.5) < 0.05 and abs(est.theta) < 0.05
    assert math.isclose(est.weight, 0.6, abs_tol=0.01)
    assert 0.0 < est.confidence < 0.6  # split: confidence reflects the share
    one = best_cluster_estimate(a, np.full(300, 0.8), CARPET, EstimateConfig())
    assert one.confidence > est.confidence


@given(arrays(float, 40, elements=st.floats(0, 1)))
@settings(max_examples=50)
def test_estimate_finite_confidence_in_unit_range(p):
    pose = np.vstack([np.linspace(-2.5, 2.5, 40), np.linspace(-1.75, 1.75, 40), np.linspace(-3, 3, 40)])
    est = best_cluster_estimate(pose, p, CARPET, EstimateConfig())
    assert all(math.isfinite(v) for v in (est.x, est.y, est.theta, est.confidence))
    assert 0.0 <= est.confidence <= 1.0


observation = st.one_of(st.integers(), st.none(), st.fixed_dictionaries({"landmark": st.lists(st.integers())}),
                        st.fixed_dictionaries({
    "landmark": st.sampled_from(["goal-blue", "goal-yellow", "beacon-pink-yellow", "nowhere"]),
    "bearing": st.floats(-1e6, 1e6) | st.just(float("nan")),
    "distance": st.none() | st.floats(0, 20) | st.floats(0, 1e300) | st.just(float("inf")),
    "confidence": st.floats(0, 1),
}))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3),
                          st.lists(observation, max_size=4)), min_size=1, max_size=6),
       st.sampled_from([(0.1, 1.1, 0.01, 0.001), (-2.0, 1.0, 0.3, -0.2)]))
def test_localizer_stays_finite_under_extreme_inputs(steps, coefficients):
    from onboard.landmarks.config import FilterConfig
    from onboard.landmarks.distance_correction import DistanceCorrection
    from onboard.landmarks.field import load_field
    from onboard.landmarks.localizer import Localizer

    # the second correction goes negative below its range (extrapolated: -2 m at 0 m)
    loc = Localizer(load_field(), FilterConfig(particles=64), DistanceCorrection(coefficients, (0.3, 4.0)))
    t = 0.0
    for dx, dy, dth, obs in steps:
        t += 1 / 30
        loc.odometry(t, dx, dy, dth)
        est = loc.landmarks(t, obs)
        assert np.all(np.isfinite(loc.pf.pose)) and np.all(np.isfinite(loc.pf.p))
        assert np.all(loc.pf.p >= 0) and np.all(loc.pf.p <= 1)
        assert all(np.isfinite(v) for v in (est.x, est.y, est.theta, est.confidence))
        assert 0 <= est.confidence <= 1


@settings(max_examples=80)
@given(arrays(float, 30, elements=st.floats(1e-300, 1e300)), st.floats(1e-100, 1e100))
def test_estimate_normalises_weights(w, scale):
    """Only relative probabilities matter: scaling every weight changes nothing."""
    rng = np.random.default_rng(0)
    pose = np.vstack([rng.uniform(-2, 2, 30), rng.uniform(-1, 1, 30), rng.uniform(-3, 3, 30)])
    w = w / w.max()  # keep the sum finite
    m1, c1 = weighted_estimate(pose, w)
    m2, c2 = weighted_estimate(pose, w * scale)
    assert np.all(np.isfinite(m1)) and np.all(np.isfinite(c1))
    np.testing.assert_allclose(m1, m2, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(c1, c2, rtol=1e-9, atol=1e-12)


@given(st.lists(st.one_of(st.floats(-1e6, 1e3), st.just(float("-inf")), st.just(float("nan"))), min_size=5, max_size=5))
def test_importance_weights_stay_finite_and_normalised(logl):
    pf = ParticleFilter(5, np.random.default_rng(0), (-1, 1, -1, 1), initial_probability=0.2)
    pf.weight(np.array(logl))
    assert np.all(np.isfinite(pf.p)) and pf.p.sum() == pytest.approx(1.0)
    pf.resample_uniform()
    assert np.allclose(pf.p, 0.2)
