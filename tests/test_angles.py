import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from onboard.angles import circular_mean, wrap_angle, wrap_angle_fast

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@given(finite)
def test_wrap_angle_range_and_equivalence(a):
    w = float(wrap_angle(a))
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_wrap_angle_values():
    assert wrap_angle(0.0) == 0.0
    assert math.isclose(wrap_angle(3 * math.pi / 2), -math.pi / 2)
    assert math.isclose(wrap_angle(-3 * math.pi / 2), math.pi / 2)
    np.testing.assert_allclose(wrap_angle(np.array([2 * math.pi, 7.0])), [0.0, 7.0 - 2 * math.pi], atol=1e-12)


def test_circular_mean_across_the_wrap():
    m = circular_mean([math.pi - 0.1, -math.pi + 0.1])
    assert math.isclose(abs(m), math.pi, abs_tol=1e-9)
    assert math.isclose(circular_mean([0.0, 1.0], [3.0, 1.0]), math.atan2(math.sin(1.0), 3 + math.cos(1.0)))


@given(finite)
def test_wrap_angle_fast_agrees(a):
    w = float(wrap_angle_fast(a))
    assert -math.pi - 1e-9 <= w <= math.pi + 1e-9
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)
