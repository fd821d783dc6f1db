"""The filter's optimised hot paths equal their plain reference implementations
(tests/reference_models.py) on seeded inputs: to 1e-12, or exactly where the
result is an integer or the arithmetic is the same, including every shortcut
that skips work (one row per observation, every particle in the cluster, an
empty or fresh landmark history, the carried estimate, batched reseeding)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import reference_models as ref
from onboard.filter.config import EstimateConfig, MotionNoise
from onboard.filter.estimate import best_cluster, best_cluster_estimate, carried_estimate, weighted_estimate
from onboard.filter.motion_model import compose, compose_one, motion_sigmas, sample_motion
from onboard.filter.particle_filter import low_variance_resample
from onboard.landmarks.config import FilterConfig, HistoryConfig, SensorModel
from onboard.landmarks.distance_correction import DistanceCorrection
from onboard.landmarks.landmark_history import LandmarkHistory, merge_observations
from onboard.landmarks.localizer import Localizer
from onboard.landmarks.sensor_model import observation_likelihood

CARPET = (-2.5, 2.5, -1.75, 1.75)
seeds = st.integers(0, 2**32 - 1)


def poses(rng, n, spread=1.0, centre=(0.0, 0.0, 0.0)):
    """n poses on the carpet: uniform (spread 1) or a cluster (spread < 1) around centre."""
    x = np.clip(centre[0] + spread * rng.uniform(-2.5, 2.5, n), -2.5, 2.5)
    y = np.clip(centre[1] + spread * rng.uniform(-1.75, 1.75, n), -1.75, 1.75)
    t = np.angle(np.exp(1j * (centre[2] + spread * rng.uniform(-np.pi, np.pi, n))))
    return np.stack([x, y, t])


@st.composite
def frames(draw):
    """A frame's candidate rows: K observations, each of a unique landmark or of a
    group of look-alikes, with bearings, distances (some missing) and confidences."""
    rng = np.random.default_rng(draw(seeds))
    n_landmarks = draw(st.integers(1, 8))
    field_xy = rng.uniform(-3.0, 3.0, (n_landmarks, 2))
    k = draw(st.integers(1, 5))
    groups = [rng.choice(n_landmarks, size=draw(st.integers(1, min(3, n_landmarks))), replace=False)
              for _ in range(k)]
    look_alikes = draw(st.booleans())
    if not look_alikes:
        groups = [g[:1] for g in groups]
    cand_index = np.concatenate(groups)
    cand_obs = np.repeat(np.arange(k), [len(g) for g in groups])
    bearing = rng.uniform(-np.pi, np.pi, k)
    distance = np.where(rng.random(k) < 0.3, np.nan, rng.uniform(0.2, 6.0, k))
    confidence = rng.choice([0.0, 0.3, 0.9, 1.0], k)
    n = draw(st.integers(1, 50))
    return field_xy, cand_index, cand_obs, (bearing, distance, confidence), poses(rng, n)


@settings(max_examples=300, deadline=None)
@given(frames(), st.booleans(), st.floats(0.05, 0.5), st.sampled_from([0.0, 0.01, 0.2]), st.sampled_from([50.0, 2e4]))
def test_the_log_space_sensor_model_equals_the_product_of_similarities(frame, use_distance, sigma, outliers, sharp):
    field_xy, cand_index, cand_obs, obs, pose = frame
    sensor = SensorModel(distance_sigma=sigma, outlier_rate=outliers, bearing_sharpness=sharp)
    got, n_got = observation_likelihood(pose, field_xy, cand_index, cand_obs, obs, sensor, use_distance)
    want, n_want = ref.observation_likelihood(pose, field_xy, cand_index, cand_obs, obs, sensor, use_distance)
    assert n_got == n_want
    # atol: a similarity below float64's smallest normal (2.2e-308) is 0 in the product form before its
    # confidence's power lifts it; the log form keeps it: at the lowest confidence drawn here (0.3) that is
    # up to (2.2e-308) ** 0.3 = 5e-93 where the reference says 0
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=np.finfo(float).tiny ** 0.3)


@settings(max_examples=100, deadline=None)
@given(seeds, st.integers(1, 300), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.3, 0.3))
def test_the_in_place_motion_update_equals_compose_on_the_same_draws(seed, n, dx, dy, dtheta):
    noise = MotionNoise()
    pose = poses(np.random.default_rng(seed), n)
    want = ref.sample_motion(pose, dx, dy, dtheta, *motion_sigmas(dx, dy, dtheta, 1 / 30, noise),
                             np.random.default_rng(seed + 1).standard_normal((3, n)))
    got = sample_motion(pose.copy(), dx, dy, dtheta, 1 / 30, noise, np.random.default_rng(seed + 1))
    np.testing.assert_array_equal(got, want)  # the same operations in the same order


@settings(max_examples=200, deadline=None)
@given(seeds, st.integers(1, 500), st.sampled_from(["random", "equal", "one", "zeros", "nan"]))
def test_low_variance_resampling_picks_the_same_particles(seed, n, kind):
    rng = np.random.default_rng(seed)
    w = {"random": rng.random(n), "equal": np.full(n, 0.5), "one": np.eye(1, n, rng.integers(n))[0],
         "zeros": np.zeros(n), "nan": np.full(n, np.nan)}[kind]
    m = int(rng.integers(1, 2 * n + 1))
    got = low_variance_resample(w, np.random.default_rng(seed), m)
    want = ref.low_variance_resample(w, np.random.default_rng(seed).random(), m)
    np.testing.assert_array_equal(got, want)


def reference_estimate(pose, p, carpet, cfg, probabilities=True):
    """best_cluster_estimate from the reference parts."""
    member, block = ref.best_cluster(pose, p, carpet, cfg.cluster_cell)
    pm = p[member]
    total = float(p.sum())
    mean, cov = ref.weighted_estimate(pose[:, member], pm)
    weight = block / total if total > 0 else len(pm) / len(p)
    spread = math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))
    mean_p = (float(pm.sum()) / len(pm) if len(pm) else 0.0) if probabilities else 1.0
    confidence = min(1.0, max(0.0, mean_p * weight * math.exp(-spread / cfg.confidence_spread)))
    return mean, cov, confidence, weight, member


@settings(max_examples=300, deadline=None)
@given(seeds, st.integers(1, 400), st.sampled_from([1.0, 0.3, 0.05]), st.booleans(), st.booleans())
def test_the_best_cluster_estimate_equals_the_plain_one(seed, n, spread, probabilities, some_zero):
    rng = np.random.default_rng(seed)
    centre = (rng.uniform(-2.5, 2.5), rng.uniform(-1.75, 1.75), rng.uniform(-np.pi, np.pi))
    pose = poses(rng, n, spread, centre)
    p = rng.random(n)
    if some_zero:
        p[rng.random(n) < 0.2] = 0.0
    cfg = EstimateConfig()
    mean, cov, confidence, weight, member = reference_estimate(pose, p, CARPET, cfg, probabilities)
    members = best_cluster(pose, p, CARPET, cfg.cluster_cell)
    np.testing.assert_array_equal(np.arange(n) if members is None else members, np.flatnonzero(member))
    est = best_cluster_estimate(pose, p, CARPET, cfg, probabilities)
    np.testing.assert_allclose([est.x, est.y], mean[:2], rtol=0, atol=1e-12)
    assert abs(math.remainder(est.theta - mean[2], 2 * math.pi)) < 1e-12
    np.testing.assert_allclose(est.cov, cov, rtol=1e-9, atol=1e-12)
    assert math.isclose(est.confidence, confidence, rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(est.weight, weight, rel_tol=1e-12)


def test_every_particle_in_the_cluster_takes_the_shortcut():
    rng = np.random.default_rng(3)
    pose = poses(rng, 400, 0.02, (1.0, 0.5, 3.1))
    assert best_cluster(pose, rng.random(400), CARPET, 0.4) is None
    pose[:, 0] = (-2.5, -1.75, 0.0)  # one far away: the cluster is the rest
    np.testing.assert_array_equal(best_cluster(pose, np.ones(400), CARPET, 0.4), np.arange(1, 400))


@settings(max_examples=100, deadline=None)
@given(seeds, st.integers(1, 300), st.sampled_from(["random", "zeros"]))
def test_weighted_estimate_equals_the_plain_one(seed, n, kind):
    rng = np.random.default_rng(seed)
    pose = poses(rng, n, 0.5, (0.0, 0.0, 3.0))
    w = rng.random(n) if kind == "random" else np.zeros(n)
    mean, cov = weighted_estimate(pose, w)
    want_mean, want_cov = ref.weighted_estimate(pose, w)
    np.testing.assert_allclose(mean[:2], want_mean[:2], rtol=0, atol=1e-12)
    assert abs(math.remainder(mean[2] - want_mean[2], 2 * math.pi)) < 1e-12
    np.testing.assert_allclose(cov, want_cov, rtol=1e-9, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(seeds, st.integers(1, 20))
def test_the_merge_equals_the_plain_one(seed, k):
    rng = np.random.default_rng(seed)
    index = rng.integers(0, 6, k)
    d, o = rng.uniform(0.1, 6.0, k), rng.uniform(-np.pi, np.pi, k)
    px, py, conf = d * np.cos(o), d * np.sin(o), rng.choice([0.0, 0.4, 1.0], k)
    for got, want in zip(merge_observations(index, px, py, conf, 6), ref.merge_observations(index, px, py, conf, 6)):
        if got.dtype.kind == "f":
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        else:
            np.testing.assert_array_equal(got, want)


@settings(max_examples=100, deadline=None)
@given(seeds, st.integers(4, 48))
def test_the_odometry_frame_history_equals_shifting_every_vector(seed, capacity):
    """Random walks with sightings, clock jumps and long gaps: the same observations
    expire, and the merged ones agree, as with eqs. 7-8 applied to every vector."""
    rng = np.random.default_rng(seed)
    limits = HistoryConfig(capacity=capacity)
    fast, plain = LandmarkHistory(limits, 6), ref.LandmarkHistory(limits, 6)
    t = 0.0
    for step in range(200):
        dx, dy, dtheta = rng.normal(0.01, 0.01), rng.normal(0.0, 0.005), rng.normal(0.0, 0.02)
        if rng.random() < 0.02:
            dx, dtheta = 0.3, 1.0  # a shove: everything goes stale at once
        for h in (fast, plain):
            h.move(dx, dy, dtheta)
        t += 1 / 30 if rng.random() > 0.02 else rng.choice([-2.0, 5.0])  # the clock jumps now and then
        for h in (fast, plain):
            h.expire(t)
        np.testing.assert_array_equal(fast.valid, plain.valid)
        k = int(rng.integers(0, 4))
        obs = rng.integers(0, 6, k), rng.uniform(0.3, 5.0, k), rng.uniform(-np.pi, np.pi, k), rng.random(k)
        for h in (fast, plain):
            h.add(t, *obs)
        np.testing.assert_array_equal(fast.valid, plain.valid)
        if len(plain) and step % 5 == 0:
            for got, want in zip(fast.merged(), plain.merged()):
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_a_scalar_correction_equals_the_array_one():
    beacon = DistanceCorrection((0.05, 1.1, -0.01), (0.3, 4.0))
    cals = [DistanceCorrection((0.1, 0.9, 0.01), (0.3, 5.0)),
            DistanceCorrection((0.1, 0.9, 0.01, 0.001), (0.3, 5.0), (("beacon", beacon),)),
            DistanceCorrection(kinds=(("beacon", beacon),))]  # no shared polynomial: other kinds uncorrected
    for cal in cals:
        for x in (0.05, 0.3, 1.7, 4.0, 4.5, 7.0):
            for kind in ("beacon", "goal"):
                value, in_range = cal.correct(np.array([x]), np.array([kind]))
                assert cal.correct_one(x, kind) == (value[0], bool(in_range[0]))


def test_compose_one_is_compose():
    rng = np.random.default_rng(5)
    for _ in range(100):
        args = (*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi), *rng.normal(0, 0.1, 2), rng.normal(0, 1.0))
        got, want = compose_one(*args), compose(*args)
        np.testing.assert_allclose(got[:2], want[:2], rtol=0, atol=1e-15)
        assert abs(math.remainder(got[2] - want[2], 2 * math.pi)) < 1e-15


@pytest.fixture(scope="module")
def sim_run():
    """A 20 s simulated figure-8 with kidnaps: (field, calibration, [(odometry, landmarks)])."""
    from hal.sim.scenarios import simulate
    from onboard.landmarks.field import load_field
    from tools.experiments.sim_calibration import simulated_calibration

    field = load_field()
    cycles, odo = [], None
    for rec in simulate(field, "figure-8", 20.0, seed=9, disturbance="kidnap", every=7.0):
        if rec["type"] == "odometry":
            odo = rec
        elif rec["type"] == "landmarks" and odo is not None:
            cycles.append((odo, rec))
    return field, simulated_calibration(field), cycles


def test_the_estimate_is_the_particles_after_an_update_and_carried_by_odometry_between(sim_run):
    field, cal, cycles = sim_run
    loc = Localizer(field, FilterConfig(), cal, seed=2)
    carried = 0
    for odo, lm in cycles:
        before = loc.estimate()
        loc.odometry(odo["t"], odo["dx"], odo["dy"], odo["dtheta"])
        est = loc.landmarks(lm["t"], lm["observations"])
        fresh = loc.pf.estimate(loc.cfg.estimate)
        if lm["observations"]:
            assert (est.x, est.y, est.theta, est.confidence) == (fresh.x, fresh.y, fresh.theta, fresh.confidence)
        else:
            carried += 1
            moved = carried_estimate(before, odo["dx"], odo["dy"], odo["dtheta"], field.carpet)
            assert (est.x, est.y, est.theta, est.weight) == (moved.x, moved.y, moved.theta, moved.weight)
            # grown by the noise: its volume (a turn's shear may move spread between x, y and theta; det G is 1)
            assert np.linalg.det(est.cov) >= np.linalg.det(before.cov) and est.confidence <= before.confidence
            assert math.hypot(est.x - fresh.x, est.y - fresh.y) < 0.05 or fresh.confidence < 0.5  # the cloud's mean
    assert carried > 50
    loc.reset((1.0, 0.5, 0.3))
    assert math.hypot(loc.estimate().x - 1.0, loc.estimate().y - 0.5) < 0.05  # a reset recomputes it


def test_batched_reseeding_replaces_at_the_same_rate(sim_run):
    """While the fit is good, min_every frames' worth of the minimum at once: over a run,
    about as many particles reseeded as replacing the minimum in every frame."""
    field, cal, cycles = sim_run
    counts = {}
    for every in (1, 4):
        cfg = FilterConfig()
        cfg = dataclasses.replace(cfg, reseed=dataclasses.replace(cfg.reseed, min_every=every, max_fraction=0.0,
                                                                  min_fraction=0.01))
        loc = Localizer(field, cfg, cal, seed=2)
        for odo, lm in cycles:
            loc.odometry(odo["t"], odo["dx"], odo["dy"], odo["dtheta"])
            loc.landmarks(lm["t"], lm["observations"])
        counts[every] = loc.stats.reseeded
    assert counts[1] > 100 and abs(counts[4] - counts[1]) <= 0.1 * counts[1]
