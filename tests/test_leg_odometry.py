"""Odometry from leg joint angles: kinematics, the rigid fit, and against the
simulator's trot (whose joint angles follow what its legs do)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.runtime.leg_odometry import LEGS, LegGeometry, LegOdometry, foot_positions, leg_angles, rigid_motion_2d
from tools.experiments.odometry_drift import dead_reckon

GEO = LegGeometry()


@given(st.lists(st.floats(-0.6, 0.6), min_size=4, max_size=4), st.lists(st.floats(-0.2, 0.6), min_size=4, max_size=4),
       st.lists(st.floats(0.05, 2.0), min_size=4, max_size=4))
@settings(max_examples=200)
def test_inverse_kinematics_inverts_forward_kinematics(j1, j2, j3):
    angles = np.stack([j1, j2, j3], axis=1)
    feet = foot_positions(angles, GEO)
    np.testing.assert_allclose(leg_angles(feet, GEO), angles, atol=1e-7)


def test_forward_kinematics_conventions():
    feet = foot_positions(np.zeros((4, 3)), GEO)  # hanging straight down under the hips
    np.testing.assert_allclose(feet[:, 2], -(GEO.upper + GEO.lower))
    np.testing.assert_allclose(feet[:, :2], GEO.hips()[:, :2])
    fwd = foot_positions(np.tile([0.3, 0.0, 0.0], (4, 1)), GEO)
    assert np.all(fwd[:, 0] > GEO.hips()[:, 0])  # positive rotator swings the foot forward
    out = foot_positions(np.tile([0.0, 0.3, 0.0], (4, 1)), GEO)
    assert out[0, 1] > GEO.hip_y and out[1, 1] < -GEO.hip_y  # positive abductor: outward on both sides


@given(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.3, 0.3))
def test_rigid_fit_recovers_an_exact_motion(dx, dy, dth):
    before = np.array([[0.1, 0.06], [-0.1, -0.06], [0.08, -0.07]])
    c, s = math.cos(dth), math.sin(dth)
    after = np.stack([c * (before[:, 0] - dx) + s * (before[:, 1] - dy),
                      -s * (before[:, 0] - dx) + c * (before[:, 1] - dy)], axis=1)
    np.testing.assert_allclose(rigid_motion_2d(before, after), (dx, dy, dth), atol=1e-12)


@pytest.mark.parametrize("use_contacts", [True, False])
def test_joint_odometry_follows_the_legs(field, use_contacts):
    """With or without paw contacts, dead reckoning from the joints stays within 2 %
    of the distance walked of what the legs did (encoder noise only)."""
    r = dead_reckon(field, use_contacts=use_contacts)
    position, heading = r.per_metre("joints", "legs")
    assert r.walked > 6.0 and r.unusable == 0
    assert position < 0.02 and heading < math.radians(1.0)


def test_joint_odometry_drift_against_truth_is_the_slip(field):
    """Against truth the joints see what the legs did, not how the feet slipped:
    the drift per metre is about the simulator's 8 % slip and its curving."""
    r = dead_reckon(field)
    position, _ = r.per_metre("joints")
    assert 0.04 < position < 0.15


def test_runtime_localizes_on_leg_odometry(field, calibration, tmp_path):
    from onboard.runtime.launcher import build, parse_launch

    cal = tmp_path / "cal.toml"
    cal.write_text(calibration.to_toml())
    robot = tmp_path / "robot.toml"
    robot.write_text('[runtime]\nodometry = "legs"\n')
    runtime, _ = build(parse_launch(["--config", str(robot), "--hal", "sim://?seed=6", "--task", "figure-8",
                                     "--telemetry", "none", "--calibration", str(cal), "--fast"]))
    errors = []
    for _ in range(600):
        runtime.run(cycles=runtime.cycles + 1)
        tx, ty, _ = runtime.truth
        errors.append(math.hypot(runtime.estimate.x - tx, runtime.estimate.y - ty))
    assert runtime.driver.leg_odometry is not None and runtime.driver.leg_odometry.unusable == 0
    assert np.mean(errors[300:]) < 0.2


def test_missing_or_bad_joints_are_unusable_not_fatal():
    odo = LegOdometry(GEO)
    assert odo.update({"head_pan": 0.1}) is None
    assert odo.update({f"{leg}_{k}": float("nan") for leg in LEGS for k in (1, 2, 3)}) is None
    assert odo.update({f"{leg}_{k}": "x" for leg in LEGS for k in (1, 2, 3)}) is None
    assert odo.unusable == 3
