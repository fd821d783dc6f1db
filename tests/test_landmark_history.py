"""Eqs. 7-10 against hand-computed values."""

import math

import numpy as np

from onboard.landmarks.config import HistoryConfig
from onboard.landmarks.landmark_history import LandmarkHistory, expired, merge_observations, shift_vectors


def test_eq7_8_translation_only_is_the_papers_subtraction():
    px, py = shift_vectors(np.array([1.0]), np.array([0.5]), 0.2, -0.1, 0.0)
    np.testing.assert_allclose([px[0], py[0]], [0.8, 0.6])


def test_eq7_8_with_rotation():
    # landmark straight ahead at 1 m; robot turns 90 deg left in place: it is now on the right
    px, py = shift_vectors(np.array([1.0]), np.array([0.0]), 0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose([px[0], py[0]], [0.0, -1.0], atol=1e-12)


def test_eq9_confidence_weighted_merge():
    index = np.array([2, 2, 0])
    d = np.array([1.0, 2.0, 3.0])
    o = np.array([0.1, 0.4, -3.1])
    conf = np.array([1.0, 0.5, 0.8])
    seen, D, O, P = merge_observations(index, d * np.cos(o), d * np.sin(o), conf, 4)
    np.testing.assert_array_equal(seen, [0, 2])
    np.testing.assert_allclose(D, [3.0, (1.0 + 0.5 * 2.0) / 1.5])
    # bearings 0.1 and 0.4 weighted 1 : 0.5 -> circular mean close to the linear 0.2
    assert math.isclose(O[1], math.atan2(math.sin(0.1) + 0.5 * math.sin(0.4), math.cos(0.1) + 0.5 * math.cos(0.4)))
    assert abs(O[1] - 0.2) < 0.005
    np.testing.assert_allclose(P, [0.8, 0.75])


def test_eq9_bearings_across_the_wrap():
    index = np.array([0, 0])
    o = np.array([math.pi - 0.05, -math.pi + 0.05])
    _, _, O, _ = merge_observations(index, np.cos(o), np.sin(o), np.ones(2), 1)
    assert math.isclose(abs(O[0]), math.pi, abs_tol=1e-9)


def test_eq10_thresholds():
    lim = HistoryConfig()  # 3 s, 15 cm, 10 deg
    age = np.array([2.9, 3.1, 0.0, 0.0, 0.0, 0.0])
    travel = np.array([0.0, 0.0, 0.14, 0.16, 0.0, 0.0])
    turn = np.array([0.0, 0.0, 0.0, 0.0, math.radians(9.9), math.radians(10.1)])
    np.testing.assert_array_equal(expired(age, travel, turn, lim), [False, True, False, True, False, True])


def test_history_store_move_expire_merge():
    h = LandmarkHistory(HistoryConfig(capacity=4), n_landmarks=3)
    h.add(0.0, np.array([0]), np.array([2.0]), np.array([0.0]), np.array([1.0]))
    h.move(0.1, 0.0, 0.0)  # walked 10 cm towards it
    h.add(0.1, np.array([1]), np.array([1.0]), np.array([math.pi / 2]), np.array([1.0]))
    seen, D, O, _ = h.merged()
    np.testing.assert_array_equal(seen, [0, 1])
    np.testing.assert_allclose(D, [1.9, 1.0])
    h.move(0.1, 0.0, 0.0)  # 20 cm since the first: it expires, the second (10 cm) stays
    h.expire(0.2)
    seen, D, O, _ = h.merged()
    np.testing.assert_array_equal(seen, [1])
    assert len(h) == 1
    # overfilling keeps the newest
    for k in range(6):
        h.add(1.0 + k, np.array([2]), np.array([1.0]), np.array([0.0]), np.array([1.0]))
    assert len(h) == 4 and h.t[h.valid].min() == 3.0
