"""Issue 9: robot safety states. Fallen and picked-up detection from the
accelerometer and foot loads, the vision cue, and what the runtime does about
them, in the simulator."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from conftest import FakeClock
from onboard.runtime.safety import SafetyConfig, SafetyMonitor

UP = {"acc_x": 0.0, "acc_y": 0.0, "acc_z": 9.81, "load_lf": 0.25, "load_rf": 0.25, "load_lh": 0.25, "load_rh": 0.25}
SIDE = dict(UP, acc_y=9.81, acc_z=0.2, load_lf=0.0, load_rf=0.0, load_lh=0.0, load_rh=0.0)
AIR = dict(UP, load_lf=0.0, load_rf=0.0, load_lh=0.0, load_rh=0.0)


def _events(monitor, sequence, dt=1 / 30):
    out, t = [], 0.0
    for joints, seconds in sequence:
        for _ in range(int(round(seconds / dt))):
            t += dt
            e = monitor.update(t, joints)
            if e:
                out.append((round(t, 2), e))
    return out


def test_a_fall_and_getting_up():
    m = SafetyMonitor()
    events = _events(m, [(UP, 1.0), (SIDE, 2.0), (UP, 2.0)])
    assert [e for _, e in events] == ["fell", "got-up"]
    assert 1.25 <= events[0][0] <= 1.4 and 3.9 <= events[1][0] <= 4.1  # after 0.3 s on its side, 1 s upright
    assert m.counts["falls"] == 1 and not m.paused


def test_a_pick_up_and_put_down():
    m = SafetyMonitor()
    events = _events(m, [(UP, 1.0), (AIR, 3.0), (UP, 1.0)])
    assert [e for _, e in events] == ["lifted", "put-down"]
    assert m.counts["pickups"] == 1


def test_a_short_stumble_is_not_a_fall_and_a_trot_is_not_a_pick_up():
    m = SafetyMonitor()
    trot = dict(UP, load_lf=0.5, load_rf=0.0, load_lh=0.0, load_rh=0.5)  # two feet down: still all the weight
    assert _events(m, [(UP, 0.5), (SIDE, 0.2), (trot, 2.0)]) == []


def test_a_clock_jump_back_restarts_the_timers():
    m = SafetyMonitor()
    assert m.update(10.0, SIDE) is None
    assert m.update(5.0, SIDE) is None  # 5 s back: not 'on its side for -5 s'
    assert m.update(5.2, SIDE) is None and m.update(5.35, SIDE) == "fell"


@given(st.dictionaries(st.sampled_from(list(UP)), st.one_of(st.floats(), st.integers(), st.text(max_size=3),
                                                            st.none()), max_size=7),
       st.floats(allow_nan=True, allow_infinity=True))
def test_any_readings_are_safe(joints, t):
    m = SafetyMonitor()
    m.update(0.0 if not math.isfinite(t) else t, joints)  # never raises, whatever the controller sends


def test_vision_cue_when_a_confident_estimate_is_contradicted():
    m = SafetyMonitor(SafetyConfig(lost_seconds=1.0))
    assert m.vision(0.0, 0.9, 0.8) is None  # confident and fitting: armed
    events = [m.vision(0.1 * k, 0.05, 0.3) for k in range(1, 15)]
    assert events.count("lost") == 1 and m.counts["lost"] == 1


def _run(disturbance, safety, seed, cycles=1200):
    from onboard.landmarks.field import load_field
    from onboard.runtime.launcher import build, parse_launch
    from tools.experiments.sim_calibration import simulated_calibration

    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(f"[safety]\nenabled = {'true' if safety else 'false'}\n")
    launch = parse_launch(["--config", f.name, "--hal",
                           f"sim://?seed={seed}&scenario=figure-8&disturbance={disturbance}&every=15&hold=4",
                           "--telemetry", "none"])
    rt, _ = build(dataclasses.replace(launch, calibration=simulated_calibration(load_field())))
    clock = FakeClock()  # deterministic: --fast's virtual clock lets wall time into the head's pan
    rt.clock, rt.sleep, rt._t0 = clock, clock.sleep, clock()
    errors = []
    rt.run(cycles, after_cycle=lambda r: errors.append(math.hypot(r.estimate.x - r.truth[0], r.estimate.y - r.truth[1])))
    rt.backend.close()
    return np.array(errors), rt.stats()


@pytest.mark.parametrize("disturbance, counter, most", [("fall", "falls", 0.9), ("pickup", "pickups", 1.0)])
def test_the_runtime_pauses_through_falls_and_pick_ups(disturbance, counter, most):
    """40 s of figure-8 with a fall (or a pick-up, put down at random) every 15 s, on a
    deterministic clock, seeds 3-5: every event detected and updates paused meanwhile.
    After falls the mean error is at least 10 % lower than the same runs without
    safety states (75 % of it here). After pick-ups it is not higher (91 %): the
    legged filter's reseeding already recovers from a random put-down about as
    fast as spreading the particles does; what the safety state adds there is not
    walking the particles while the robot is in the air."""
    with_safety, without = [], []
    for seed in (3, 4, 5):
        e, stats = _run(disturbance, True, seed)
        assert stats[counter] == 2 and stats["paused_records"] > 0 and stats["safety_state"] == 0
        with_safety.append(e)
        without.append(_run(disturbance, False, seed)[0])
    assert np.mean(np.concatenate(with_safety)) < most * np.mean(np.concatenate(without))


def test_falls_pick_ups_and_put_downs_are_said_as_they_happen(capsys):
    """The console said only "no camera frame or scan for 2.0 s (the filter runs on
    odometry)" through a pick-up, which was wrong: the filter is paused."""
    _, stats = _run("pickup", True, 3, cycles=1200)
    err = capsys.readouterr().err
    assert stats["pickups"] == 2
    assert err.count("the robot was picked up: the filter pauses") == 2
    assert err.count("the robot was put down: global localization") >= 1
    assert "(the filter runs on odometry)" not in err
