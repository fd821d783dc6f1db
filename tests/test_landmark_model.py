"""Eqs. 4-5 and the distance similarity against hand-computed values."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from onboard.landmarks.config import SensorModel
from onboard.landmarks.sensor_model import observation_likelihood
from reference_models import bearing_similarity, distance_similarity, expected_bearing_distance  # eq. 4, plainly


def test_eq4_hand_values():
    assert bearing_similarity(0.3, 0.3) == 1.0
    # |diff| = pi/10 -> w = 0.1 -> exp(-50 * 0.01) = exp(-0.5)
    assert math.isclose(bearing_similarity(math.pi / 10, 0.0), math.exp(-0.5))
    # difference just under 2 pi: w = 1.9, second branch: exp(-50 (2 - 1.9)^2)
    assert math.isclose(bearing_similarity(0.0, math.pi / 10), math.exp(-0.5))
    assert math.isclose(bearing_similarity(2 * math.pi - math.pi / 10, 0.0), math.exp(-0.5))
    # opposite directions: w = 1 -> exp(-50)
    assert math.isclose(bearing_similarity(math.pi, 0.0), math.exp(-50))
    # sharpness is the 50 of eq. 4
    assert math.isclose(bearing_similarity(math.pi / 10, 0.0, sharpness=20.0), math.exp(-0.2))


@given(st.floats(-20, 20), st.floats(-20, 20))
def test_eq4_bounded_symmetric_periodic(a, b):
    s = float(bearing_similarity(a, b))
    assert 0.0 <= s <= 1.0
    assert math.isclose(s, float(bearing_similarity(b, a)), rel_tol=1e-6, abs_tol=1e-12)
    assert math.isclose(s, float(bearing_similarity(a + 2 * math.pi, b)), rel_tol=1e-6, abs_tol=1e-12)


def test_distance_similarity_relative_error():
    assert distance_similarity(2.0, 2.0, 0.15) == 1.0
    # ln(1.1)/0.1 -> exp(-0.5 (ln 1.1 / 0.1)^2)
    assert math.isclose(distance_similarity(1.1, 1.0, 0.1), math.exp(-0.5 * (math.log(1.1) / 0.1) ** 2))
    # scale-free: 10 % short at 1 m scores like 10 % short at 4 m
    assert math.isclose(distance_similarity(0.9, 1.0, 0.1), distance_similarity(3.6, 4.0, 0.1))


def test_expected_bearing_distance():
    pose = np.array([[0.0, 1.0], [0.0, 0.0], [0.0, math.pi / 2]])
    b, d = expected_bearing_distance(pose, np.array([[1.0, 1.0]]))
    np.testing.assert_allclose(d, [[math.sqrt(2), 1.0]])
    np.testing.assert_allclose(b, [[math.pi / 4, 0.0]], atol=1e-12)


def test_eq5_product_over_landmarks_and_distance_factor():
    field_xy = np.array([[1.0, 0.0], [0.0, 1.0]])
    pose = np.array([[0.0], [0.0], [0.0]])
    obs = (np.array([0.1, math.pi / 2]), np.array([1.2, np.nan]), np.array([1.0, 1.0]))
    idx = np.array([0, 1])
    p, nf = observation_likelihood(pose, field_xy, idx, np.arange(2), obs, SensorModel(), use_distance=False)
    assert nf == 2
    assert math.isclose(p[0], math.exp(-50 * (0.1 / math.pi) ** 2))
    p, nf = observation_likelihood(pose, field_xy, idx, np.arange(2), obs, SensorModel(distance_sigma=0.2), True)
    assert nf == 3
    expected = math.exp(-50 * (0.1 / math.pi) ** 2) * math.exp(-0.5 * (math.log(1.2) / 0.2) ** 2)
    assert math.isclose(p[0], expected)


def test_confidence_tempers_and_look_alikes_take_the_best():
    field_xy = np.array([[1.0, 0.0], [0.0, 1.0]])
    pose = np.zeros((3, 1))
    obs = (np.array([0.0]), np.array([np.nan]), np.array([0.5]))
    # one observation of a non-unique landmark, candidates: both landmarks
    p, _ = observation_likelihood(pose, field_xy, np.array([1, 0]), np.array([0, 0]), obs, SensorModel(), False)
    assert math.isclose(p[0], 1.0)  # matches landmark 0 exactly
    obs = (np.array([0.3]), np.array([np.nan]), np.array([0.5]))
    p, _ = observation_likelihood(pose, field_xy, np.array([0]), np.array([0]), obs, SensorModel(), False)
    assert math.isclose(p[0], math.exp(-50 * (0.3 / math.pi) ** 2) ** 0.5)
