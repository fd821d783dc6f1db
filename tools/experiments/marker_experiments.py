"""The reflective-marker paper's corridor experiments (issue 7), one run per call.

The robot drives a fixed trajectory along the corridor's major axis (steered
by the true pose, as the paper's robot was driven), the simulated scanner
(hal.sim.corridor_sim) scans at 10 Hz and the scan localizer updates as AMCL does
(after 0.2 m of travel: one "iteration"). Each `run_*` returns plain numbers;
all randomness comes from the seed.

- case 1, `run_gaussian`: AMCL's usual Gaussian initial pose. The operator's
  guess is off from the truth by a draw from the same covariance the cloud is
  spread with (AMCL's defaults: 0.5 m, 0.5 m, pi/12), so the covariance is
  honest about the guess. Error per iteration.
- case 2, `run_clusters`: three equal Gaussian clusters, one at the truth, one
  at its mirror image in the corridor (which the walls cannot tell apart) and
  one shifted along it; r_c = weight of the correct cluster / weight of the
  next, per iteration, and where each marker is passed.
- case 3, `run_kidnap`: the cloud starts 2 m from the truth along the corridor
  (it does not cover it); converged or not at the end.
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from hal.sim.corridor_sim import CorridorSimConfig, simulate_corridor
from onboard.runtime.driver import Driver
from onboard.angles import wrap_angle
from onboard.laser.occupancy_map import load_map
from onboard.filter.particle_filter import log_mean_exp, low_variance_resample
from onboard.laser.scan_localizer import ScanFilterConfig, ScanLocalizer, scan_arrays
from onboard.laser.scan_model import scan_log_likelihood, select_beams

AXIS_Y = 1.0  # m: the corridor's major axis (its walls at y = 0 and 2)
AMCL_INITIAL_SIGMA = (0.5, 0.5, math.pi / 12)  # AMCL's initial_cov_xx, _yy, _aa as standard deviations
GAUSSIAN_PATH = ((3.0, AXIS_Y), (8.0, AXIS_Y))  # the ends stay out of a 4 m range
CLUSTER_PATH = ((1.0, AXIS_Y), (11.0, AXIS_Y))  # end to end, past every marker
CLUSTER_SIGMA = (0.2, 0.2, 0.1)  # m, m, rad: each of the three clusters
CLUSTER_SHIFT = 3.0  # m along the corridor: the third cluster
KIDNAP_PATH = ((4.5, AXIS_Y), (7.5, AXIS_Y))
KIDNAP_OFFSET = -2.0  # m along the corridor: where the wrong cloud starts
KIDNAP_SIGMA = (0.2, 0.2, 0.05)
CONVERGED = 0.3  # m: a run has converged when its final position error is below this


@dataclass(frozen=True)
class CorridorSetup:
    """Everything a run needs (picklable)."""

    map_path: str
    sim: CorridorSimConfig
    filter: ScanFilterConfig
    speed: float = 0.3  # m/s


_GRIDS = {}


def _grid(setup):
    """The map, loaded once per worker process."""
    if setup.map_path not in _GRIDS:
        _GRIDS[setup.map_path] = load_map(setup.map_path)
    return _GRIDS[setup.map_path]


def _filter_cfg(setup, use_markers, combination=None, gamma=None, sigma_b=None, kld=False):
    m = setup.filter.model
    model = dataclasses.replace(m, use_markers=use_markers, combination=combination or m.combination,
                                gamma=gamma or m.gamma, sigma_b=sigma_b or m.sigma_b)
    return dataclasses.replace(setup.filter, model=model, kld=dataclasses.replace(setup.filter.kld, enabled=kld))


def _records(setup, path, seed, false_reflections=None):
    sim = setup.sim
    if false_reflections is not None:
        sim = dataclasses.replace(sim, scanner=dataclasses.replace(sim.scanner, false_reflections=false_reflections))
    return simulate_corridor(_grid(setup), setup.map_path, path, setup.speed, seed, sim)


def _track(loc, records):
    """Feed a drive to the localizer through the runtime's driver, as on the robot;
    per update: (position error m, heading error rad, particles, reflector beams used)."""
    out, updated, refl = [], False, 0
    driver = Driver(loc)
    for rec in records:
        kind = rec["type"]
        before = loc.updates
        step = driver.feed_safely(rec)
        if step is not None:
            e = step.estimate
            updated = loc.updates > before
            refl = _reflector_beams(rec, loc.cfg.model)
        elif kind == "truth" and updated:
            updated = False
            out.append((math.hypot(e.x - rec["x"], e.y - rec["y"]), abs(float(wrap_angle(e.theta - rec["theta"]))),
                        loc.pf.n, refl))
    return out


def _reflector_beams(rec, model):
    """Markers seen in a scan (runs of reflector beams in range), whether or not the
    filter uses them."""
    return len(_sighting(rec, model)[0])


def _sighting(rec, model):
    """The bearings (rad, scanner frame) and ranges (m) of the markers a scan shows,
    whether or not the filter uses them: what the robot passed, not what it read."""
    beams = select_beams(*scan_arrays(rec), dataclasses.replace(model, use_markers=True))
    return beams.angles[beams.marker], beams.ranges[beams.marker]


def _draw(rng, centre, sigma):
    return tuple(float(c + s * rng.standard_normal()) for c, s in zip(centre, sigma))


def run_gaussian(setup, use_markers, combination, gamma, sigma_b, seed, kld=False, false_reflections=None):
    """Case 1: error per iteration from AMCL's Gaussian initialisation (optionally with
    spurious reflections, a Poisson mean per scan)."""
    rng = np.random.default_rng(seed + 7919)  # the guess's error: its own stream, the same for every parameter set
    loc = ScanLocalizer(_grid(setup), _filter_cfg(setup, use_markers, combination, gamma, sigma_b, kld), seed=seed)
    start = (*GAUSSIAN_PATH[0], 0.0)
    guess = _draw(rng, start, AMCL_INITIAL_SIGMA)
    loc.reset_gaussian(guess, AMCL_INITIAL_SIGMA[0], AMCL_INITIAL_SIGMA[2])
    steps = _track(loc, _records(setup, GAUSSIAN_PATH, seed, false_reflections))
    pos = [s[0] for s in steps]
    return {"position": pos, "angle": [s[1] for s in steps], "particles": [s[2] for s in steps],
            "reflectors": [s[3] for s in steps], "mean": float(np.mean(pos)), "final": pos[-1]}


def mirror(pose, length=12.0, width=2.0):
    """The pose's mirror image through the corridor's centre: the same scan without markers."""
    return (length - pose[0], width - pose[1], float(wrap_angle(pose[2] + math.pi)))


def run_clusters(setup, use_markers, seed):
    """Case 2: three clusters; per iteration log10 r_c and the markers seen so far.

    A plain filter's wrong clusters lose every particle at the first marker, so
    their weight, and r_c, would be 0 and infinite from then on. The clusters'
    weights are therefore tracked as a mixture (Vermaak, Doucet and Perez 2003):
    each cluster resamples within itself and keeps its weight, updated by its
    particles' mean likelihood in log space, which is what the plain filter's
    cluster weights are in expectation while they have particles. Iteration 0
    is the start (r_c = 1, nothing seen)."""
    grid, cfg = _grid(setup), _filter_cfg(setup, use_markers)
    rng = np.random.default_rng(seed)
    start = (*CLUSTER_PATH[0], 0.0)
    centres = [start, mirror(start), (start[0] + CLUSTER_SHIFT, start[1], start[2])]
    no_recovery = dataclasses.replace(cfg, augmented=dataclasses.replace(cfg.augmented, enabled=False),
                                      reseed=dataclasses.replace(cfg.reseed, enabled=False))
    loc = ScanLocalizer(grid, no_recovery, seed=seed)  # only its particle set is used
    n = loc.pf.n // 3
    loc.pf.pose = np.hstack([np.array(c)[:, None] + np.array(CLUSTER_SIGMA)[:, None] * rng.standard_normal((3, n))
                             for c in centres])
    labels = np.repeat(np.arange(3), n)
    members = [np.flatnonzero(labels == c) for c in range(3)]
    log_w = np.log(np.full(3, 1.0 / 3))
    log_rc, seen_count, seen = [0.0], [0], set()
    travel, sighting = 0.0, None
    for rec in _records(setup, CLUSTER_PATH, seed):
        kind = rec["type"]
        if kind == "odometry":
            loc.pf.predict(rec["dx"], rec["dy"], rec["dtheta"], 1.0 / setup.sim.scan_rate, cfg.motion)
            travel += math.hypot(rec["dx"], rec["dy"])
        elif kind == "scan":
            sighting = _sighting(rec, cfg.model)
            if travel < cfg.update_min_d and len(log_rc) > 1:
                continue
            travel = 0.0
            logl = scan_log_likelihood(loc.pf.pose, select_beams(*scan_arrays(rec), cfg.model), grid, cfg.model)
            for c, idx in enumerate(members):  # each cluster's weight by its particles' mean likelihood
                log_w[c] += log_mean_exp(logl[idx])
                keep = idx[low_variance_resample(np.exp(logl[idx] - logl[idx].max()), rng)]
                loc.pf.pose[:, idx] = loc.pf.pose[:, keep]  # resampled within the cluster
            log_w -= np.logaddexp.reduce(log_w)
            log_rc.append(float((log_w[0] - max(log_w[1], log_w[2])) / math.log(10)))
            seen_count.append(None)  # filled in from the truth that follows the scan
        elif kind == "truth" and sighting is not None:
            seen |= _markers_seen(grid, rec, *sighting)
            sighting = None
            if seen_count[-1] is None:
                seen_count[-1] = len(seen)
    return {"log10_rc": log_rc, "seen": seen_count}


def _markers_seen(grid, truth, bearings, ranges, within=0.3):
    """Indices of the markers a sighting from the true pose lands within `within` m of."""
    x = truth["x"] + ranges * np.cos(truth["theta"] + bearings)
    y = truth["y"] + ranges * np.sin(truth["theta"] + bearings)
    d = np.hypot(grid.markers[:, 0, None] - x, grid.markers[:, 1, None] - y)
    return set(np.flatnonzero((d < within).any(axis=1)).tolist())


def run_kidnap(setup, use_markers, seed):
    """Case 3: the cloud starts 2 m from the truth; converged at the end or not."""
    loc = ScanLocalizer(_grid(setup), _filter_cfg(setup, use_markers), seed=seed)
    start = (*KIDNAP_PATH[0], 0.0)
    loc.reset_gaussian((start[0] + KIDNAP_OFFSET, start[1], start[2]), KIDNAP_SIGMA[0], KIDNAP_SIGMA[2])
    steps = _track(loc, _records(setup, KIDNAP_PATH, seed))
    pos = [s[0] for s in steps]
    return {"position": pos, "final": pos[-1], "converged": bool(pos[-1] < CONVERGED), "injected": loc.injected,
            "reseeded": loc.reseeded}
