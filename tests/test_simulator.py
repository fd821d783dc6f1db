"""The landmark-level simulator: determinism, field of view, bias, odometry, disturbances."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.sim.scenarios import SCENARIOS, simulate
from hal.sim.simulator import SimConfig, Simulator, distance_bias
from onboard.angles import wrap_angle
from onboard.errors import ConfigError


def test_same_seed_same_run(field):
    a = list(simulate(field, "random-walk", 10, seed=4))
    b = list(simulate(field, "random-walk", 10, seed=4))
    c = list(simulate(field, "random-walk", 10, seed=5))
    assert a == b and a != c


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_scenario_runs_and_stays_on_the_carpet(field, scenario):
    xmin, xmax, ymin, ymax = field.carpet
    truth = [r for r in simulate(field, scenario, 30, seed=1) if r["type"] == "truth"]
    assert len(truth) == 901
    assert all(xmin <= r["x"] <= xmax and ymin <= r["y"] <= ymax for r in truth)
    moved = math.hypot(truth[-1]["x"] - truth[0]["x"], truth[-1]["y"] - truth[0]["y"])
    assert (moved == 0.0) == (scenario == "stand")


def test_observations_inside_the_field_of_view(field):
    sim = Simulator(field, SimConfig(), seed=2, pose=(0.3, -0.2, 0.5))
    checked = 0
    for _ in range(300):
        sim.step(0.0, 0.0, 0.0)
        for o in sim.observe():
            lm = field.landmarks[field.index[o["landmark"]]]
            true_b = math.atan2(lm.y - sim.pose[1], lm.x - sim.pose[0]) - sim.pose[2]
            # misreads aside, every detection lies within the FOV of the head (plus noise)
            if abs(wrap_angle(true_b - o["bearing"])) < 0.2:
                assert abs(wrap_angle(true_b - sim.pan)) < SimConfig().fov / 2 + 1e-9
                checked += 1
    assert checked > 100


def test_distance_bias_shape():
    cfg = SimConfig()
    assert math.isclose(distance_bias(5.0, cfg), 0.20)
    assert distance_bias(1.0, cfg) < distance_bias(3.0, cfg) < distance_bias(5.0, cfg)
    # measured at the far end of the field: about 20 % short on average
    field_far = []
    from onboard.landmarks.field import load_field

    f = load_field()
    sim = Simulator(f, cfg, seed=3, pose=(-2.0, -1.3, 0.6))
    for _ in range(600):
        sim.step(0.0, 0.0, 0.0)
        for o in sim.observe():
            if o["landmark"] == "beacon-pink-yellow" and o["distance"] is not None:
                field_far.append(o["distance"])
    true_d = math.hypot(2.35 + 2.0, 1.6 + 1.3)
    ratio = np.median(field_far) / true_d
    assert 0.78 < ratio < 0.85 and true_d > 5


def test_odometry_over_reports_the_true_motion(field):
    sim = Simulator(field, SimConfig(), seed=4, pose=(-2.0, 0.0, 0.0))
    odo = 0.0
    for _ in range(300):
        dx, _, _ = sim.step(0.3, 0.0, 0.0)
        odo += dx
    true = sim.pose[0] + 2.0
    assert math.isclose(odo, 3.0)  # 300 frames at 0.3 m/s, as commanded
    assert true < 0.95 * odo  # slip: the body walks less than the walk engine says



def _burst(field, frames, speed, cfg):
    """Walk `frames` frames at `speed` m/s, then stand until still; (odometry, true) m."""
    sim = Simulator(field, cfg, seed=2, pose=(-1.0, 0.0, 0.0))
    odo = sum(sim.step(speed, 0.0, 0.0)[0] for _ in range(frames))
    for _ in range(60):
        odo += sim.step(0.0, 0.0, 0.0)[0]
    return odo, sim.pose[0] + 1.0


def test_the_walk_moves_in_whole_steps(field):
    cfg = SimConfig(slip_translation=0.0, odometry_sigma_translation=0.0, drift=0.0)
    steps = round(cfg.step_period * cfg.rate)  # frames per step
    # a burst shorter than a step still walks the whole step: a full-speed stop overshoots
    odo, true = _burst(field, 2, 0.3, cfg)
    assert math.isclose(odo, 0.02) and math.isclose(true, 0.3 * steps / cfg.rate, rel_tol=0.02)
    # a whole number of steps walks what odometry says
    odo, true = _burst(field, 2 * steps, 0.3, cfg)
    assert math.isclose(true, odo, rel_tol=0.02)
    # the overshoot scales with the speed: slow near a target, small error (the extended motion model)
    fast = _burst(field, 2, 0.3, cfg)
    slow = _burst(field, 2, 0.03, cfg)
    assert math.isclose(slow[1] - slow[0], (fast[1] - fast[0]) / 10, rel_tol=0.05)
    # with step_period 0 the legs follow the command at once: nothing beyond the lag
    odo, true = _burst(field, 2, 0.3, SimConfig(step_period=0.0, slip_translation=0.0,
                                                 odometry_sigma_translation=0.0, drift=0.0))
    assert math.isclose(true, odo, rel_tol=0.02)

def test_collision_holds_the_body_and_kidnap_teleports(field):
    recs = list(simulate(field, "figure-8", 40, seed=6, disturbance="mixed", every=12, hold=5))
    events = [r for r in recs if r["type"] == "disturbance"]
    assert [e["kind"] for e in events] == ["collision", "kidnap", "collision"]
    t0 = events[0]["t"]
    held = [r for r in recs if r["type"] == "truth" and t0 + 0.1 <= r["t"] <= t0 + 4.9]
    assert max(abs(r["x"] - held[0]["x"]) + abs(r["y"] - held[0]["y"]) for r in held) == 0.0
    odo = [r for r in recs if r["type"] == "odometry" and t0 + 0.1 <= r["t"] <= t0 + 4.9]
    assert sum(math.hypot(r["dx"], r["dy"]) for r in odo) > 0.5  # legs keep walking
    tk = events[1]["t"]
    before = [r for r in recs if r["type"] == "truth" and r["t"] < tk][-1]
    after = next(r for r in recs if r["type"] == "truth" and r["t"] >= tk)
    assert math.hypot(after["x"] - before["x"], after["y"] - before["y"]) > 0.05 or abs(after["theta"] - before["theta"]) > 0.1


def test_bad_scenario_and_disturbance(field):
    with pytest.raises(ConfigError, match="unknown scenario"):
        list(simulate(field, "moonwalk", 1))
    with pytest.raises(ConfigError, match="unknown disturbance"):
        list(simulate(field, "stand", 1, disturbance="earthquake"))


@settings(max_examples=100, deadline=None)
@given(st.dictionaries(st.sampled_from(["name", "length", "width", "border", "landmarks", "extra"]),
                       st.none() | st.integers() | st.floats() | st.text(max_size=5)
                       | st.lists(st.dictionaries(st.sampled_from(["id", "kind", "x", "y", "height", "unique"]),
                                                  st.none() | st.floats() | st.text(max_size=4) | st.booleans(),
                                                  max_size=6), max_size=3),
                       max_size=6))
def test_field_parser_only_raises_config_error(data):
    from onboard.landmarks.field import field_from_dict

    try:
        field_from_dict(data)
    except ConfigError:
        pass


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=200))
def test_config_parser_only_raises_config_error(tmp_path_factory, text):
    from onboard.runtime.config import load_config
    from onboard.landmarks.distance_correction import load_calibration

    p = tmp_path_factory.mktemp("c") / "x.toml"
    p.write_text(text)
    for loader in (load_config, load_calibration):
        try:
            loader(p)
        except ConfigError:
            pass


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "").replace('"', "") + '"'
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return repr(v)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(["filter", "filter.motion", "filter.sensor", "filter.capped_step",
                        "filter.landmark_history", "filter.reseed", "filter.estimate", "other"]),
       st.dictionaries(st.sampled_from(["particles", "history", "up", "down", "max_age", "capacity",
                                        "fit_threshold", "smoothing", "trans_per_metre", "distance_sigma", "weighting",
                                        "outlier_rate", "distances", "bearing_correlation_time",
                                        "cluster_cell", "enabled", "bogus"]),
                       st.booleans() | st.integers(-10**6, 10**6) | st.floats() | st.text(max_size=4),
                       max_size=5))
def test_structured_config_only_raises_config_error(tmp_path_factory, table, values):
    from onboard.runtime.config import load_config

    p = tmp_path_factory.mktemp("c") / "robot.toml"
    p.write_text(f"[{table}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in values.items()))
    try:
        load_config(p)
    except ConfigError as e:
        assert "\n" not in str(e)
