"""The landmark filter with a calibrated (sharp) sensor (issue 31): motion noise that does not
depend on the record rate, the outlier floor, correlated readings counted once, the
agreement that triggers reseeding, importance weighting, and what happens in a long stretch
without sightings and at the first sightings after it."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from onboard.filter.config import MotionNoise
from onboard.filter.motion_model import sample_motion
from onboard.landmarks.config import FilterConfig, HistoryConfig, ReseedConfig, SensorModel
from onboard.landmarks.field import load_field
from onboard.landmarks.localizer import Localizer, frame_agreement
from onboard.landmarks.sensor_model import (BEARING_SPAN, bearing_sigma, observation_likelihood, outlier_floor,
                                            reading_counts, sharpness_of)
from onboard.filter.particle_filter import chi2_quantile

N = 20000  # particles to measure a spread with: its sampling error is about 0.5 %


def _spread(noise, v, w, seconds, pieces, seed):
    """Standard deviations (x, y, theta) of N particles moved from the origin by an arc of v m/s
    and w rad/s for `seconds`, reported in `pieces` equal records (each a constant-curvature step)."""
    from tools.importers.range_bearing import arc

    pose = np.zeros((3, N))
    rng = np.random.default_rng(seed)
    dt = seconds / pieces
    dx, dy, dth = (float(a) for a in arc(v, w, dt))
    for _ in range(pieces):
        sample_motion(pose, dx, dy, dth, dt, noise, rng)
    return pose.std(axis=1)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 0.5), st.floats(-0.5, 0.5), st.floats(0.5, 4.0), st.sampled_from([2, 10]),
       st.integers(0, 2**31))
def test_the_same_motion_in_more_records_gets_the_same_spread(v, w, seconds, pieces, seed):
    """Motion noise densities (MotionNoise): one record, or the same motion split into 2 or 10,
    spreads the particles alike. (Only the heading's noise, acting on the rest of the path, differs
    with the split: a quarter to a third of its variance, kept small here.)"""
    noise = MotionNoise(trans_per_metre=0.05, trans_per_radian=0.01, trans_per_second=0.02, rot_per_radian=0.01,
                        rot_per_metre=0.005, rot_per_second=0.005)
    one = _spread(noise, v, w, seconds, 1, seed)
    many = _spread(noise, v, w, seconds, pieces, seed + 1)
    assert np.allclose(many, one, rtol=0.08), (one, many)


def test_the_spread_grows_with_the_square_root_of_the_distance():
    noise = MotionNoise(trans_per_metre=0.1, trans_per_radian=0.0, trans_per_second=0.0, rot_per_radian=0.0,
                        rot_per_metre=0.0, rot_per_second=0.0)
    s1 = _spread(noise, 0.5, 0.0, 2.0, 5, 1)  # 1 m
    s4 = _spread(noise, 0.5, 0.0, 8.0, 20, 2)  # 4 m
    assert s1[0] == pytest.approx(0.1, rel=0.05) and s4[0] == pytest.approx(0.2, rel=0.05)


def test_the_outlier_floor():
    assert outlier_floor(0.01, BEARING_SPAN, 0.0) == math.inf  # the paper's model: none
    q = outlier_floor(0.01, BEARING_SPAN, 0.02)
    # where the Gaussian falls to the outliers' density: (1 - r) N(e) = r / span
    e = 0.01 * math.sqrt(q)
    g = 0.98 * math.exp(-0.5 * q) / (math.sqrt(2 * math.pi) * 0.01)
    assert g == pytest.approx(0.02 / BEARING_SPAN, rel=1e-9) and 3.0 < e / 0.01 < 5.0
    assert outlier_floor(0.01, BEARING_SPAN, 0.2) < q  # more outliers: a higher floor


def test_one_outlier_cannot_rule_a_pose_out():
    """A frame with one wild bearing: the pose that explains the other readings keeps a likelihood
    bounded below by the floor, where without outliers modelled it falls to nothing."""
    field_xy = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]])
    pose = np.zeros((3, 1))
    bearing = np.array([0.0, math.pi / 2, math.pi / 2])  # the third is wild (it is at pi)
    obs = (bearing, np.full(3, np.nan), np.ones(3))
    idx = np.arange(3)
    sharp = dict(bearing_sharpness=sharpness_of(0.01))
    plain, _ = observation_likelihood(pose, field_xy, idx, idx, obs, SensorModel(**sharp), False)
    robust, _ = observation_likelihood(pose, field_xy, idx, idx, obs, SensorModel(**sharp, outlier_rate=0.02), False)
    assert plain[0] < 1e-300 and robust[0] == pytest.approx(math.exp(-0.5 * outlier_floor(0.01, BEARING_SPAN, 0.02)))


def test_bearing_sigma_and_sharpness_are_inverse():
    assert bearing_sigma(SensorModel()) == pytest.approx(math.pi / 10)  # eq. 4's 50: 18 deg
    assert bearing_sigma(SensorModel(bearing_sharpness=sharpness_of(0.012))) == pytest.approx(0.012)


@given(st.lists(st.floats(0.0, 100.0), min_size=1, max_size=20), st.floats(0.01, 20.0))
def test_reading_counts_are_shares_of_a_reading(elapsed, tau):
    c = reading_counts(np.array(elapsed), tau)
    assert np.all((c >= 0) & (c <= 1)) and np.all(np.diff(c[np.argsort(elapsed)]) >= 0)  # later: more new
    assert np.all(reading_counts(np.array(elapsed), 0.0) == 1.0)  # every reading independent
    assert reading_counts(np.array([np.inf]), tau)[0] == 1.0  # a first sighting is whole
    assert reading_counts(np.array([-1.0]), tau)[0] == 1.0  # a clock that stepped back: nothing known


def test_n_correlated_readings_carry_what_n_rho_apart_do():
    """AR(1): n readings rho = exp(-dt / tau) apart inform like n (1 - rho) / (1 + rho) independent ones."""
    tau, dt = 2.0, 0.25
    rho = math.exp(-dt / tau)
    assert reading_counts(np.array([dt]), tau)[0] == pytest.approx((1 - rho) / (1 + rho))


def test_agreement_is_one_within_the_noise_and_falls_beyond():
    for k in (1, 2, 6):
        bound = float(chi2_quantile(k, 2.326))
        assert frame_agreement(-0.5 * bound * 0.99, k, 2.326) == 1.0
        assert frame_agreement(-0.5 * (bound + 2.0 * k), k, 2.326) == pytest.approx(math.exp(-1.0))
    rng = np.random.default_rng(3)  # a pose at the truth agrees about 99 % of the time
    q = (rng.standard_normal((20000, 4)) ** 2).sum(axis=1)
    assert 0.985 < np.mean([frame_agreement(-0.5 * v, 4, 2.326) == 1.0 for v in q]) < 0.995


def _calibrated(**changes):
    """A filter for a sharp sensor, as calib noise writes it."""
    sensor = SensorModel(bearing_sharpness=sharpness_of(0.01), distance_sigma=0.03, outlier_rate=0.01,
                         distances="metric")
    motion = MotionNoise(trans_per_metre=0.05, trans_per_radian=0.01, trans_per_second=0.005, rot_per_radian=0.08,
                         rot_per_metre=0.02, rot_per_second=0.01)
    cfg = FilterConfig(weighting="importance", sensor=sensor, motion=motion,
                       reseed=ReseedConfig(fit_threshold=0.0, min_fraction=0.0),
                       landmark_history=HistoryConfig(max_turn=0.01))
    return dataclasses.replace(cfg, **changes)


def _frame(field, pose, rng, sigma_b=0.01, sigma_d=0.03, max_range=4.0, fov=math.pi):
    """The landmarks seen from `pose` within max_range and +-fov rad of the heading, with noise."""
    out = []
    for lm in field.landmarks:
        d = math.hypot(lm.x - pose[0], lm.y - pose[1])
        b = math.remainder(math.atan2(lm.y - pose[1], lm.x - pose[0]) - pose[2], 2 * math.pi)
        if d < max_range and abs(b) < fov:
            out.append({"landmark": lm.id, "bearing": b + sigma_b * rng.standard_normal(),
                        "distance": d * (1 + sigma_d * rng.standard_normal())})
    return out


@pytest.fixture(scope="module")
def field():
    return load_field()


def _track(loc, field, seconds, rng, v=0.2, w=0.2, sightings=True, start=(0.0, -1.0, 0.0), rate=30, noise=None,
           fov=math.pi):
    """Drive an arc for `seconds` at `rate` Hz (by default a circle of 1 m about the field's centre),
    the odometry exact or the truth off it by MotionNoise `noise`, frames with or without
    sightings; returns the truth after it and the estimates at every frame."""
    from onboard.filter.motion_model import motion_sigmas

    x, y, th = start
    t0 = loc.last_odometry_t or 0.0
    est, truths = [], []
    for k in range(1, int(seconds * rate) + 1):
        t = t0 + k / rate
        dx, dth = v / rate, w / rate
        st, sr = motion_sigmas(dx, 0.0, dth, 1.0 / rate, noise) if noise else (0.0, 0.0)
        tx, ty, tth = dx + st * rng.standard_normal(), st * rng.standard_normal(), dth + sr * rng.standard_normal()
        mid = th + 0.5 * tth
        c, s = math.cos(mid), math.sin(mid)
        x, y, th = x + c * tx - s * ty, y + s * tx + c * ty, math.remainder(th + tth, 2 * math.pi)
        loc.odometry(t, dx, 0.0, dth)
        est.append(loc.landmarks(t, _frame(field, (x, y, th), rng, fov=fov) if sightings else []))
        truths.append((x, y, th))
    return (x, y, th), est, truths


def test_importance_weighting_localizes_from_a_uniform_start_and_does_not_reseed_while_it_agrees(field):
    rng = np.random.default_rng(0)
    loc = Localizer(field, _calibrated(), seed=1)
    truth, est, _ = _track(loc, field, 10.0, rng, start=(0.0, -1.0, 0.0))
    assert math.hypot(est[-1].x - truth[0], est[-1].y - truth[1]) < 0.05
    before = loc.stats.reseeded
    truth, est, _ = _track(loc, field, 10.0, rng, start=truth)
    errors = [math.hypot(e.x - t[0], e.y - t[1]) for e, t in [(est[-1], truth)]]
    assert errors[0] < 0.05
    assert loc.stats.reseeded - before < 0.02 * loc.pf.n * 300  # a few frames at most, where the noise ran high


def test_a_long_stretch_unseen_grows_the_cloud_and_the_first_sightings_pull_it_in(field):
    """30 s without a sighting: the reported covariance grows with the distance travelled (not frozen
    at the last update's); the first sightings after it, which agree with the estimate, move it
    less than its own spread and far less than 1 m, and reseed nothing."""
    rng = np.random.default_rng(4)
    loc = Localizer(field, _calibrated(), seed=2)
    truth, est, _ = _track(loc, field, 8.0, rng)
    spread = [float(np.trace(est[-1].cov[:2, :2]))]
    truth, blind, _ = _track(loc, field, 30.0, rng, start=truth, v=0.1, w=0.1, sightings=False)
    spread += [float(np.trace(e.cov[:2, :2])) for e in blind[::30]]
    assert all(b > a for a, b in zip(spread, spread[1:]))  # grows all along
    cloud = np.sqrt(np.var(loc.pf.pose[0]) + np.var(loc.pf.pose[1]))
    assert math.sqrt(spread[-1]) == pytest.approx(cloud, rel=0.5)  # the estimate says what the set shows
    assert blind[-1].confidence < est[-1].confidence
    reseeded = loc.stats.reseeded
    last = blind[-1]
    truth, after, _ = _track(loc, field, 2.0, rng, start=truth, v=0.1, w=0.1)
    moved = max(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip([last] + after, after))
    assert moved < max(3 * math.sqrt(spread[-1]), 0.1) and moved < 1.0
    assert math.hypot(after[-1].x - truth[0], after[-1].y - truth[1]) < 0.05
    assert loc.stats.reseeded == reseeded  # the sightings agree with the set: no reseeding


def test_a_kidnap_disagrees_and_reseeds_back(field):
    rng = np.random.default_rng(5)
    loc = Localizer(field, _calibrated(), seed=3)
    truth, _, _ = _track(loc, field, 6.0, rng)
    before = loc.stats.reseeded
    truth, est, _ = _track(loc, field, 6.0, rng, start=(0.0, 1.0, math.pi))  # carried to the far side of the circle
    assert loc.stats.reseeded > before
    assert math.hypot(est[-1].x - truth[0], est[-1].y - truth[1]) < 0.1


def test_odometry_lag_applies_the_motion_when_it_happens(field):
    """With odometry_lag, an increment reported at t moves the particles once an input at t + lag comes."""
    loc = Localizer(field, _calibrated(odometry_lag=0.2, motion=MotionNoise(0, 0, 0, 0, 0, 0)), seed=1)
    loc.reset((0.0, 0.0, 0.0), 1e-9, 1e-9)
    loc.odometry(1.0, 0.5, 0.0, 0.0)
    assert abs(loc.estimate().x) < 1e-6  # not yet
    loc.odometry(1.1, 0.0, 0.0, 0.0)
    assert abs(loc.estimate().x) < 1e-6
    loc.landmarks(1.2, [])  # the frame at t + lag: it has happened
    assert loc.estimate().x == pytest.approx(0.5, abs=1e-6)
    assert loc.stats.odometry == 1  # the one at 1.1 is still held


def test_calibrated_noise_beats_the_defaults_on_sharp_sightings(field):
    """A camera of +-0.5 rad at 10 Hz with a sharp sensor (0.01 rad bearings, 3 % ranges) on a robot
    whose odometry is off by the calibrated noise: the filter set to that noise tracks better than
    the defaults (eq. 4's 18 deg; 3.7-5.7 cm against 5.6-6.9 measured on seeds 0-3), over 3 seeds."""
    errs = {}
    for name, cfg in (("defaults", dataclasses.replace(FilterConfig(), sensor=SensorModel(distances="metric"))),
                      ("calibrated", _calibrated())):
        e = []
        for seed in (0, 1, 2):
            rng = np.random.default_rng(seed)
            loc = Localizer(field, cfg, seed=seed)
            truth, _, _ = _track(loc, field, 10.0, rng, rate=10, noise=_calibrated().motion, fov=0.5)
            _, est, truths = _track(loc, field, 50.0, rng, start=truth, rate=10, noise=_calibrated().motion, fov=0.5)
            e.append(np.mean([math.hypot(a.x - b[0], a.y - b[1]) for a, b in zip(est, truths)]))
        errs[name] = float(np.mean(e))
    assert errs["calibrated"] < 0.9 * errs["defaults"], errs
