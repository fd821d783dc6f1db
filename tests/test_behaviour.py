"""On-board behaviour: go-to-point with and without the extended motion model, head scanning."""

import math

import numpy as np

from onboard.behaviour.behaviour import BehaviourConfig, HeadScanner, go_to_point, walk_speed


def test_extended_motion_model_slows_inside_300mm():
    emm = BehaviourConfig()
    plain = BehaviourConfig(extended_motion_model=False)
    assert walk_speed(1.0, emm) == walk_speed(0.3, emm) == 0.3
    assert math.isclose(walk_speed(0.15, emm), 0.15)
    assert math.isclose(walk_speed(0.01, emm), 0.03)  # never below 10 % of full speed
    assert walk_speed(0.01, plain) == 0.3


def test_go_to_point_faces_then_aligns_then_arrives():
    cfg = BehaviourConfig()
    # far, target behind: turn in place first
    (vx, vy, vth), arrived = go_to_point((0, 0, 0), (-2, 0, 0), cfg)
    assert not arrived and abs(vx) < 1e-9 and abs(vth) == cfg.max_turn_rate
    # far, ahead: walk forward at full speed
    (vx, vy, vth), _ = go_to_point((0, 0, 0), (2, 0, 1.0), cfg)
    assert math.isclose(vx, 0.3) and abs(vy) < 1e-9 and vth == 0
    # close, to the left, with a target heading: strafe and turn to the heading
    (vx, vy, vth), _ = go_to_point((0, 0, 0), (0.0, 0.2, 0.5), cfg)
    assert vy > 0 and abs(vx) < 1e-9 and vth > 0
    # within tolerance: stop
    assert go_to_point((0, 0, 0), (0.03, 0.0, 0.05), cfg) == ((0.0, 0.0, 0.0), True)
    # in position but misaligned: turn only
    (vx, vy, vth), arrived = go_to_point((0, 0, 0), (0.03, 0.0, 1.0), cfg)
    assert not arrived and vx == vy == 0 and vth > 0


def test_head_scans_back_and_forth():
    cfg = BehaviourConfig()
    h = HeadScanner(cfg)
    pans = np.array([h.pan(t) for t in np.arange(0, 10, 1 / 30)])
    assert math.isclose(pans.max(), cfg.pan_limit, rel_tol=0.02)
    assert math.isclose(pans.min(), -cfg.pan_limit, rel_tol=0.02)
    assert np.abs(np.diff(pans)).max() <= cfg.pan_speed / 30 + 1e-9


def test_closed_loop_reaches_a_point_by_the_estimate(field, calibration):
    from hal.sim.simulator import SimConfig
    from onboard.landmarks.config import FilterConfig
    from tools.experiments.paper import ClosedLoop, Setup

    setup = Setup(field, FilterConfig(), calibration, SimConfig(), BehaviourConfig())
    loop = ClosedLoop(setup, "all", 3, (0.0, 0.0, 0.0))
    loop.stand(5.0)
    took, arrived = loop.go_to((1.0, 0.5, math.pi / 2), 40.0)
    assert arrived and took < 20
    pos, ang = loop.true_error((1.0, 0.5, math.pi / 2))
    assert pos < 0.3 and ang < math.radians(20)
