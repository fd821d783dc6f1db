"""The laser robot in the corridor (issue 7): the marker term's two readings, one
beam per marker seen, the reflection fit and reseeding, the corridor simulator and
its sim:// backend, the runtime localizing by laser, and the experiments' report."""

import json
import math
from conftest import driver_of

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.sim.corridor_sim import CorridorSim, CorridorSimConfig, simulate_corridor
from hal.registry import open_backend
from hal.sim.scanner_sim import ScannerConfig
from onboard.resources import shipped_path
from onboard.angles import wrap_angle
from onboard.laser.config import ScanFilterConfig
from onboard.laser.occupancy_map import load_map
from onboard.laser.scan_localizer import ScanLocalizer, scan_arrays
from onboard.laser.scan_model import ScanModelConfig, marker_beams, marker_fit, scan_log_likelihood, select_beams

CORRIDOR = shipped_path("maps", "corridor.yaml")


@pytest.fixture(scope="module")
def grid():
    return load_map(CORRIDOR)


def _scan_from(grid, pose, **scanner):
    from hal.sim.scanner_sim import SimScanner

    rec = SimScanner(grid, ScannerConfig(max_range=4.0, range_sigma=0.0, **scanner), seed=3).scan(pose, 0.0)
    return scan_arrays(rec)


@given(st.lists(st.booleans(), max_size=60))
def test_one_marker_beam_per_run_of_reflector_beams(flags):
    beams = marker_beams(flags)
    runs = sum(1 for i, f in enumerate(flags) if f and (i == 0 or not flags[i - 1]))
    assert len(beams) == runs
    assert all(flags[b] for b in beams)  # each is inside its run
    assert np.all(np.diff(beams) > 0)


def test_product_gamma_cancels_and_mixture_gamma_does_not(grid):
    angles, ranges, refl = _scan_from(grid, (6.0, 1.0, 0.0))
    assert refl.any()
    poses = np.array([[6.0, 6.3, 5.6], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])

    def weights(**kw):
        cfg = ScanModelConfig(max_range=4.0, **kw)
        ll = scan_log_likelihood(poses, select_beams(angles, ranges, refl, cfg), grid, cfg)
        w = np.exp(ll - ll.max())
        return w / w.sum()

    np.testing.assert_allclose(weights(combination="product", gamma=1.0), weights(combination="product", gamma=5.0),
                               rtol=2e-6)  # the per-cell terms are float32: equal to float32's precision
    assert weights(combination="mixture", gamma=10.0)[0] > weights(combination="mixture", gamma=1.0)[0]


def test_a_spurious_reflection_costs_the_product_the_true_pose_but_not_the_mixture(grid):
    """A reflective patch on the wall opposite the markers: the product's true pose
    pays N(d_b) with d_b metres; the mixture's costs as much as any other pose's."""
    angles, ranges, refl = _scan_from(grid, (6.0, 1.0, 0.0))
    left = np.argmin(np.abs(angles - np.pi / 2))  # the beam to the y = 2 wall, where there is no marker
    spurious = refl.copy()
    spurious[left - 2:left + 3] = True
    truth = np.array([[6.0], [1.0], [0.0]])
    for combination, most in (("product", None), ("mixture", 0.5)):
        cfg = ScanModelConfig(max_range=4.0, combination=combination)
        drop = (scan_log_likelihood(truth, select_beams(angles, ranges, refl, cfg), grid, cfg)
                - scan_log_likelihood(truth, select_beams(angles, ranges, spurious, cfg), grid, cfg))[0]
        if most is None:
            assert drop > 20.0
        else:
            assert drop < most


def test_marker_fit_tells_a_right_set_from_a_shifted_one(grid):
    angles, ranges, refl = _scan_from(grid, (6.0, 1.0, 0.0))
    cfg = ScanModelConfig(max_range=4.0)
    right = np.array([[6.0], [1.0], [0.0]]) + np.random.default_rng(0).normal(0, [[0.03], [0.03], [0.01]], (3, 200))
    wrong = right + np.array([[1.0], [0.0], [0.0]])
    w = np.full(200, 1 / 200)
    beams = select_beams(angles, ranges, refl, cfg)
    assert marker_fit(right, w, beams, grid, cfg) > 0.6
    assert marker_fit(wrong, w, beams, grid, cfg) < 0.1
    assert math.isnan(marker_fit(right, w, select_beams(angles, ranges, np.zeros_like(refl), cfg), grid, cfg))


def test_recovery_poses_stay_inside_the_corridor(grid):
    """Unknown space beyond the walls is no place for the robot: neither the uniform
    prior nor recovery poses go there."""
    loc = ScanLocalizer(grid, ScanFilterConfig(particles=3000), seed=0)
    x, y = loc.pf.pose[0], loc.pf.pose[1]
    assert np.all((x > 0.0) & (x < 12.0) & (y > 0.0) & (y < 2.0))
    angles, ranges, refl = _scan_from(grid, (6.0, 1.0, 0.0))
    poses = loc._poses_from_reflections(500, select_beams(angles, ranges, refl, loc.cfg.model))
    assert poses.shape[1] > 50
    assert np.all((poses[1] > 0.19) & (poses[1] < 1.81))
    assert loc.bounds == pytest.approx((0.2, 11.8, 0.2, 1.8))


@pytest.mark.parametrize("rec, message", [
    ({"t": 0}, "malformed scan"),
    ({"angle_min": 0, "angle_increment": 0.1, "ranges": [1.0, 2.0], "reflector": [0]}, "2 ranges and 1 reflector"),
    ({"angle_min": "x", "angle_increment": 0.1, "ranges": [], "reflector": []}, "malformed scan"),
    ({"angle_min": float("nan"), "angle_increment": 0.1, "ranges": [], "reflector": []}, "not finite"),
])
def test_malformed_scans_are_rejected_before_anything_changes(grid, rec, message):
    loc = ScanLocalizer(grid, ScanFilterConfig(particles=100), seed=0)
    before = loc.pf.pose.copy()
    with pytest.raises(ValueError, match=message):
        loc.scan(rec)
    np.testing.assert_array_equal(loc.pf.pose, before)
    assert loc.updates == 0


def test_unusable_ranges_are_no_endpoints():
    angles, ranges, refl = scan_arrays({"angle_min": 0.0, "angle_increment": 0.5, "ranges": [1.0, -1, float("inf")],
                                        "reflector": [0, 1, 0]})
    assert np.isnan(ranges[1:]).all() and refl.tolist() == [False, True, False]


def test_corridor_sim_odometry_and_truth(grid):
    sim = CorridorSim(grid, CorridorSimConfig(scale_sigma=0.05), seed=4, pose=(2.0, 1.0, 0.0))
    odo = 0.0
    for _ in range(50):  # 5 s at 0.4 m/s
        o, scan, truth = sim.step((0.4, 0.0, 0.0))
        odo += o["dx"]
        assert scan["type"] == "scan" and len(scan["ranges"]) == 541 and truth["t"] == o["t"] == scan["t"]
    assert odo == pytest.approx(2.0)
    assert truth["x"] - 2.0 == pytest.approx(2.0 * sim.scale, abs=0.05)  # the wheel-scale error, plus slip
    assert abs(sim.scale - 1.0) > 0.0
    a = list(simulate_corridor(grid, CORRIDOR, [(3, 1), (5, 1)], seed=7))
    b = list(simulate_corridor(grid, CORRIDOR, [(3, 1), (5, 1)], seed=7))
    assert a == b and a[0]["map"] == str(CORRIDOR) and a[-1]["x"] == pytest.approx(5.0, abs=0.1)


def test_false_reflections_flag_runs_of_returning_beams(grid):
    _, ranges, refl = _scan_from(grid, (6.0, 1.0, 0.0), false_reflections=3.0)
    _, _, clean = _scan_from(grid, (6.0, 1.0, 0.0))
    extra = refl & ~clean
    assert extra.any() and np.all(np.isfinite(ranges[extra]))


@pytest.mark.parametrize("url, message", [
    ("sim://?map=maps/none.yaml", "cannot read"),
    (f"sim://?map={CORRIDOR}&people=-1", "'people' must be >= 0"),
    (f"sim://?map={CORRIDOR}&x=1", "give all of x, y and theta"),
    (f"sim://?map={CORRIDOR}&colour=red", "unknown parameter"),
])
def test_bad_corridor_urls_are_one_line_errors(url, message):
    from onboard.errors import LeggedMclError

    with pytest.raises(LeggedMclError, match=message):
        open_backend(url)


def test_the_runtime_localizes_by_laser_and_replays_exactly(tmp_path):
    """`legged-mcl run --hal sim://?map=...`: global localization from a uniform
    prior while patrolling, recorded; the replay gives the same estimates."""
    from conftest import record_run, replay_estimates

    log = tmp_path / "corridor.log"
    live, stats = record_run(["--hal", f"sim://?map={CORRIDOR}&seed=2", "--task", "patrol", "--seed", "2"], 500, log)
    assert live.cfg.rate == 10.0  # the scan rate
    e, (tx, ty, _) = live.estimate, live.truth
    assert math.hypot(e.x - tx, e.y - ty) < 0.2 and e.confidence > 0.5
    assert stats["bad_records"] == 0 and stats["scans_used"] > 50
    assert replay_estimates(log) == live.estimates


def test_the_runtime_counts_bad_scans_and_goes_on(grid):
    from onboard.behaviour.behaviour import BehaviourConfig
    from onboard.runtime.config import RuntimeConfig
    from onboard.runtime.loop import Runtime
    from hal.base import Backend

    class Garbage(Backend):
        k = 0

        def poll(self):
            self.k += 1
            return [{"type": "scan", "t": self.k, "ranges": "far"},
                    {"type": "scan", "t": self.k, "angle_min": 0, "angle_increment": 0.1, "ranges": [1.0],
                     "reflector": [0, 1]},
                    {"type": "landmarks", "t": self.k, "observations": []}]  # no field: not this localizer's

    loc = ScanLocalizer(grid, ScanFilterConfig(particles=200), seed=0)
    rt = Runtime(Garbage(), driver_of(loc), RuntimeConfig(task="scan", telemetry=""), BehaviourConfig(),
                 clock=lambda: 0.0, sleep=lambda s: None)
    stats = rt.run(cycles=20)
    assert stats["cycles"] == 20 and stats["bad_records"] == 60 and stats["scans_used"] == 0


def test_field_tasks_need_a_field(grid):
    from onboard.behaviour.behaviour import BehaviourConfig
    from onboard.runtime.config import RuntimeConfig
    from onboard.runtime.loop import Runtime

    loc = ScanLocalizer(grid, ScanFilterConfig(particles=50), seed=0)
    with pytest.raises(ValueError, match="needs a field"):
        Runtime(open_backend(f"sim://?map={CORRIDOR}"), driver_of(loc), RuntimeConfig(task="figure-8"), BehaviourConfig())


def test_quick_marker_experiments_write_their_report(tmp_path, capsys):
    from tools.cli import main

    out = tmp_path / "markers"
    assert main(["experiment", "markers", "--quick", "--out", str(out), "--jobs", "2"]) == 0
    printed = capsys.readouterr().out
    # 2 runs at 2000 particles: cases 1 and 2 must pass; case 3's 9-of-10 needs the full run
    # (and tests/test_scan_model.py's 10 runs), so here its two lines need only be there
    lines = [line for line in printed.splitlines() if line.startswith(("PASS", "FAIL"))]
    assert len(lines) == 4 and all(line.startswith("PASS") for line in lines[:2]), printed
    report = (out / "report.md").read_text()
    for section in ("## Case 1", "## Case 2", "## Case 3", "## Checks"):
        assert section in report
    data = json.loads((out / "results.json").read_text())
    assert set(data["results"]) == {"markers-gaussian", "markers-clusters", "markers-kidnap"}
    for png in ("gaussian.png", "clusters.png", "kidnap.png"):
        assert (out / png).stat().st_size > 1000


def test_marker_experiment_bad_options(tmp_path, capsys):
    from tools.cli import main

    assert main(["experiment", "markers-kidnap", "--particles", "2", "--out", str(tmp_path)]) == 2
    assert "--particles" in capsys.readouterr().err
    assert main(["experiment", "markers", "--map", str(tmp_path / "no.yaml"), "--out", str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_the_laser_robot_config_is_the_defaults():
    from onboard.runtime.config import load_robot_config

    from onboard.laser.config import ScannerSpec

    robot = load_robot_config("pma0")
    assert robot.scan == ScanFilterConfig() and robot.scanner == ScannerSpec()
    assert robot.runtime.task == "patrol" and robot.runtime.hal.startswith("sim://?map=")


def test_offline_replay_of_a_laser_log(tmp_path, capsys):
    from onboard.logs.log_format import LogWriter
    from tools.cli import main

    log = tmp_path / "c.log"
    with LogWriter(log) as w:
        for rec in simulate_corridor(load_map(CORRIDOR), CORRIDOR, [(2.0, 1.0), (8.0, 1.0)], seed=5):
            w.write(rec)
    out = tmp_path / "est.jsonl"
    assert main(["replay", str(log), "--particles", "3000", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "scans" in printed and "position error mean" in printed
    lines = out.read_text().splitlines()
    assert len(lines) == sum(1 for r in simulate_corridor(load_map(CORRIDOR), CORRIDOR, [(2.0, 1.0), (8.0, 1.0)],
                                                          seed=5) if r["type"] == "scan")
    last = json.loads(lines[-1])
    assert abs(last["x"] - 8.0) < 0.3


def test_the_global_start_looks_closer_at_its_best_candidates(grid):
    """Coarse to fine: jittered copies of the best candidates, scored too, find the true pose
    where the uniform candidates alone are too sparse to have one near it (the rest of the
    draw goes to the corridor's half-turned look-alike, which the scan cannot tell apart)."""
    truth = np.array([[6.3], [1.1], [0.4]])
    angles, ranges, refl = _scan_from(grid, tuple(truth[:, 0]))

    def near_truth(rounds, seed):
        cfg = ScanFilterConfig(particles=200, global_candidates=400, global_refine_rounds=rounds)
        loc = ScanLocalizer(grid, cfg, seed=seed)
        poses = loc._candidates(select_beams(angles, ranges, refl, cfg.model), 200)
        d = np.hypot(poses[0] - truth[0], poses[1] - truth[1])
        dth = np.abs(wrap_angle(poses[2] - truth[2]))
        return np.mean((d < 0.3) & (dth < 0.15))

    coarse = [near_truth(0, seed) for seed in range(5)]
    refined = [near_truth(2, seed) for seed in range(5)]
    # measured: coarse 0 on every seed, refined 0.065-0.46 (mean 0.28) at 10 effective beams
    # (0.1-0.5 at 30: the sharper likelihood drew fewer of the jittered poses beyond 0.3 m); one
    # seed's share moves with the float paths (0.015 on another machine's), the five seeds' do not
    assert max(coarse) < 0.05 and sum(r > 0 for r in refined) >= 4 and np.mean(refined) > 0.15, (coarse, refined)
