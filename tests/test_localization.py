"""Localization quality on the simulator, against the issue's and the paper's figures.

The FA correction comes from a separate simulated calibration run (conftest).
"""

import numpy as np
import pytest

from conftest import replay_records
from hal.sim.scenarios import simulate
from onboard.landmarks.config import FilterConfig, apply_condition
from onboard.landmarks.distance_correction import IDENTITY
from tools.metrics import pose_errors, time_to_localize


def errors(field, cfg, cal, scenario, seconds, seed, **kw):
    steps = list(replay_records(simulate(field, scenario, seconds, seed=seed, **kw), cfg, cal, seed=seed))
    return pose_errors(steps)


def test_global_localization_from_uniform_prior(field, calibration):
    """Condition all, uniform prior: within 20 cm and 10 deg within 15 s of walking, 19 of 20 seeds."""
    cfg = apply_condition(FilterConfig(), "all")
    ok_seeds = 0
    for seed in range(20):
        steps = list(replay_records(simulate(field, "random-walk", 15.0, seed=seed), cfg, calibration, seed=seed))
        t = time_to_localize(steps, 0.20, np.radians(10))
        ok_seeds += t is not None and t <= 15.0
    assert ok_seeds >= 19


def test_tracking_figure8_under_11cm(field, calibration):
    """Condition all on 5-minute undisturbed figure-8s: mean position error under 11 cm
    (after the first 10 s of global localization), over three seeds (9.6-10.9 cm measured
    on seeds 11-14; 9.0-10.2 before reseeding stopped replacing 1 % of the set in every frame:
    docs/results/landmark-logs.md)."""
    pos, ang = zip(*(errors(field, apply_condition(FilterConfig(), "all"), calibration, "figure-8", 300.0, seed)
                     for seed in (11, 12, 13)))
    assert all(len(p) == 9000 for p in pos)
    assert np.mean([p[300:].mean() for p in pos]) < 0.11
    assert np.mean([np.degrees(a[300:].mean()) for a in ang]) < 5.0


def test_all_beats_none_when_kidnapped(field, calibration):
    kw = dict(disturbance="kidnap", every=30.0)
    none_pos, _ = errors(field, apply_condition(FilterConfig(), "none"), IDENTITY, "figure-8", 300.0, 21, **kw)
    all_pos, _ = errors(field, apply_condition(FilterConfig(), "all"), calibration, "figure-8", 300.0, 21, **kw)
    assert all_pos.mean() < none_pos.mean()


def test_uncorrected_distances_hurt_and_corrected_help(field, calibration):
    """The paper's central finding (Table I): DST without FA is worse than the
    bearing-only baseline, DST+FA better."""
    res = {}
    for cond in ("none", "dst", "dst+fa"):
        pos, _ = errors(field, apply_condition(FilterConfig(), cond), calibration, "figure-8", 120.0, 31)
        res[cond] = pos[300:].mean()
    assert res["dst"] > res["none"] > res["dst+fa"]


def test_misread_landmarks_do_not_derail_tracking(field, calibration):
    """Robustness: 5 % of detections reported as another landmark of the same kind."""
    import dataclasses

    from hal.sim.simulator import SimConfig

    sim = dataclasses.replace(SimConfig(), misread_rate=0.05)
    pos, _ = errors(field, FilterConfig(), calibration, "figure-8", 120.0, 41, sim_cfg=sim)
    assert pos[300:].mean() < 0.15


def test_other_field_with_look_alike_markers():
    """Nothing assumes the paper's field: a 9 x 6 m field with the beacons and goals
    moved out and two indistinguishable markers localizes too (calibrated on it)."""
    from onboard.landmarks.field import field_from_dict, load_field
    from tools.experiments.sim_calibration import simulated_calibration

    d = load_field().to_dict()
    d.update(name="big", length=9.0, width=6.0)
    for lm in d["landmarks"]:
        lm["x"] *= 9.0 / 4.4
        lm["y"] *= 6.0 / 2.9
    d["landmarks"] += [{"id": f"m{k}", "kind": "marker", "x": 0.0, "y": y, "height": 0.2}
                       for k, y in enumerate((3.3, -3.3))]
    big = field_from_dict(d)
    pos, ang = errors(big, FilterConfig(), simulated_calibration(big), "random-walk", 60.0, 2)
    assert pos[300:].mean() < 0.25 and np.degrees(ang[300:].mean()) < 8


def test_indistinguishable_markers_help_the_legged_filter():
    """Issue 7, item 4: on a field with only the two goals, three look-alike markers on
    the sidelines (each observation scored against its best marker per particle)
    cut the tracking error: 14 cm -> 8 cm here."""
    from onboard.landmarks.field import field_from_dict, load_field
    from tools.experiments.sim_calibration import simulated_calibration

    base = load_field().to_dict()

    def field(markers):
        d = dict(base, name="goals-only", landmarks=[lm for lm in base["landmarks"] if lm["kind"] == "goal"])
        d["landmarks"] += [{"id": f"m{k}", "kind": "marker", "x": x, "y": y, "height": 0.2}
                           for k, (x, y) in enumerate(markers)]
        return field_from_dict(d)

    means = []
    for markers in ((), ((1.0, 1.6), (-0.5, 1.6), (0.4, -1.6))):
        f = field(markers)
        cal = simulated_calibration(f)
        means.append(np.mean([errors(f, FilterConfig(), cal, "figure-8", 60.0, seed)[0][300:].mean()
                              for seed in (1, 2, 3)]))
    assert means[1] < 0.7 * means[0]


def test_augmented_mcl_recovers_the_legged_filter_without_reseeding(field, calibration):
    """AMCL parity (issue 7): with landmark reseeding off, augmented MCL's random
    injection is what brings a kidnapped filter back."""
    import dataclasses

    from onboard.filter.config import AugmentedMclConfig

    base = FilterConfig()
    off = dataclasses.replace(base, reseed=dataclasses.replace(base.reseed, enabled=False))
    on = dataclasses.replace(off, augmented=AugmentedMclConfig(enabled=True))
    kw = dict(disturbance="kidnap", every=30.0)
    without = np.mean(errors(field, off, calibration, "figure-8", 120.0, 21, **kw)[0])
    with_augmented = np.mean(errors(field, on, calibration, "figure-8", 120.0, 21, **kw)[0])
    assert with_augmented < 0.6 * without


def test_coverage_is_95_percent_for_a_matching_covariance_and_falls_when_over_confident():
    from tools.metrics import covered

    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T * 1e-3 + np.diag([1e-3, 1e-3, 1e-4])  # correlated, m^2 and rad^2
    e = rng.multivariate_normal(np.zeros(3), cov, size=20000)
    covs = np.broadcast_to(cov, (len(e), 3, 3))
    assert covered(e, covs) == pytest.approx(0.95, abs=0.006)
    assert covered(e, covs / 4) < 0.6  # a cloud half as wide as the errors
    assert covered(e, covs * 4) > 0.999
    assert np.isnan(covered(np.zeros((0, 3)), np.zeros((0, 3, 3))))
