"""KLD-sampling (AMCL parity, issue 7): the bound, the adaptive resample, and the
legged filter tracking with fewer particles."""

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.landmarks.config import FilterConfig
from onboard.filter.config import KldConfig
from onboard.filter.particle_filter import ParticleFilter, kld_bound, kld_resample

CARPET = (-3.0, 3.0, -2.0, 2.0)


def test_bound_follows_the_chi_square_quantile():
    """Fox (2003): n = chi2_{k-1, 1-delta} / (2 err); the Wilson-Hilferty form is within 2 % for k >= 5."""
    from scipy.stats import chi2, norm

    k = np.array([5, 10, 50, 200, 1000])
    exact = chi2.ppf(norm.cdf(0.99), k - 1) / (2 * 0.01)
    np.testing.assert_allclose(kld_bound(k, 0.01, 0.99), exact, rtol=0.02)
    assert kld_bound(1, 0.01, 0.99) == 1.0
    assert np.all(np.diff(kld_bound(np.arange(1, 300), 0.05, 0.99)) > 0)  # more bins, more particles


def test_a_tight_cloud_needs_the_minimum_and_a_spread_one_the_maximum():
    rng = np.random.default_rng(0)
    cfg = KldConfig(enabled=True, min_particles=100, err=0.01)
    tight = np.vstack([rng.normal(1.25, 0.05, (2, 5000)), rng.normal(0.1, 0.02, 5000)])  # inside one bin
    assert len(kld_resample(tight, np.ones(5000), rng, cfg, 5000)) == 100
    spread = np.vstack([rng.uniform(-3, 3, (2, 5000)), rng.uniform(-np.pi, np.pi, 5000)])
    assert len(kld_resample(spread, np.ones(5000), rng, cfg, 5000)) == 5000


@given(st.integers(1, 400), st.integers(0, 2**32 - 1), st.floats(0.001, 0.5))
@settings(max_examples=60, deadline=None)
def test_kld_resample_gives_valid_indices_between_min_and_max(n, seed, err):
    rng = np.random.default_rng(seed)
    pose = np.vstack([rng.uniform(-3, 3, (2, n)), rng.uniform(-np.pi, np.pi, n)])
    w = rng.random(n) * (rng.random(n) < 0.5)
    cfg = KldConfig(enabled=True, min_particles=min(20, n), err=err)
    idx = kld_resample(pose, w, rng, cfg, n)
    assert min(20, n) <= len(idx) <= n
    assert idx.min() >= 0 and idx.max() < n
    if w.sum() > 0:
        assert np.all(w[idx] > 0)  # only particles with weight are drawn


def test_filter_shrinks_while_tracking_and_grows_back_on_reset():
    rng = np.random.default_rng(1)
    pf = ParticleFilter(2000, rng, CARPET, kld=KldConfig(enabled=True, min_particles=50, err=0.02))
    pf.reset_gaussian(0.0, 0.0, 0.0, 0.05, 0.02)
    pf.resample()
    assert 50 <= pf.n < 300 and pf.pose.shape == (3, pf.n) and pf.p.shape == (pf.n,)
    pf.reset_uniform()
    assert pf.n == 2000
    pf.resample()
    assert pf.n == 2000  # a uniform set needs every particle


def test_legged_filter_tracks_with_fewer_particles(field, calibration):
    """Condition all on a figure-8 with KLD-sampling at the defaults: fewer particles
    on average while tracking, error within a few cm of the fixed count."""
    from hal.sim.scenarios import simulate
    from onboard.runtime.settings import build_driver, field_from_header, landmark_settings
    from tools.metrics import pose_errors

    cfg = dataclasses.replace(FilterConfig(), kld=KldConfig(enabled=True))
    records = simulate(field, "figure-8", 120.0, seed=11)
    driver = build_driver(landmark_settings(field_from_header(next(records)), cfg, calibration, 11))
    steps, counts = [], []
    for rec in records:
        step = driver.feed(rec)
        if step is not None:
            steps.append(step)
            counts.append(driver.loc.pf.n)
    pos, _ = pose_errors(steps)
    assert np.mean(counts[300:]) < 0.8 * cfg.particles
    assert pos[300:].mean() < 0.14
