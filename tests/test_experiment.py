"""`legged-mcl experiment`: plan, determinism, and an end-to-end quick run."""

import json

import pytest

from tools.experiments import paper as ex
from tools.cli import main
from tools.commands.experiment_cmd import RECOVERY_CONDITIONS, plan


def test_plan_sizes():
    tasks = plan("all", runs=10, seed=0, minutes=120, quick=False)
    count = lambda name: sum(t[0] == name for t in tasks)  # noqa: E731
    assert count("accuracy") == 7 * 10  # six conditions and ours
    assert count("stability") == 6 * 10 * 14
    assert count("keeper") == 2 * 10
    assert count("recovery") == 3 * len(RECOVERY_CONDITIONS) * 10
    seconds = {t[4][3] for t in tasks if t[0] == "recovery"}
    assert seconds == {720.0}  # 120 min split over 10 runs


@pytest.fixture(scope="module")
def setup(field, calibration):
    from hal.sim.simulator import SimConfig
    from onboard.behaviour.behaviour import BehaviourConfig
    from onboard.landmarks.config import FilterConfig

    return ex.Setup(field, FilterConfig(), calibration, SimConfig(), BehaviourConfig())


def test_runs_are_deterministic(setup):
    assert ex.run_keeper(setup, True, 5, trips=1) == ex.run_keeper(setup, True, 5, trips=1)
    a = ex.run_recovery(setup, "all", "kidnap", 3, 40.0, every=15.0)
    assert a == ex.run_recovery(setup, "all", "kidnap", 3, 40.0, every=15.0)
    assert len(a["position"]) == 80 and max(a["since"]) <= 15.0


def test_quick_experiment_writes_report_results_and_plots(tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(["experiment", "all", "--quick", "--out", str(out), "--jobs", "2"]) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and ("PASS" in printed or "FAIL" in printed)
    report = (out / "report.md").read_text()
    for table in ("Table I", "Table II", "Table III", "Table IV", "Table V", "Table VI", "## Checks"):
        assert table in report
    assert "19.75 ± 12" in report  # the paper's figure beside ours
    data = json.loads((out / "results.json").read_text())
    assert set(data["results"]) == {"accuracy", "stability", "keeper", "recovery"}
    assert len(data["results"]["accuracy"]["none"]) == 2
    assert all(len(r["position"]) == 14 for r in data["results"]["accuracy"]["all"])
    for png in ("accuracy.png", "stability.png", "recovery.png"):
        assert (out / png).stat().st_size > 1000


def test_experiment_bad_options(tmp_path, capsys):
    assert main(["experiment", "keeper", "--runs", "0", "--out", str(tmp_path)]) == 2
    assert "--runs" in capsys.readouterr().err


@pytest.fixture(scope="module")
def paper_setups():
    from types import SimpleNamespace

    from tools.commands.experiment_cmd import make_setups

    return make_setups(SimpleNamespace(sim_config=None, config=None))


def test_paper_conditions_reseed_as_the_paper_describes(paper_setups):
    """Two or three landmarks, distances only once corrected, 5 % every frame; `ours` the defaults."""
    from onboard.landmarks.config import FilterConfig

    r = paper_setups["paper"].filter_cfg.reseed
    assert (r.single_landmark, r.distances, r.min_fraction, r.max_fraction) == (False, "corrected", 0.05, 0.05)
    assert paper_setups["ours"].filter_cfg == FilterConfig()


def test_paper_kidnap_recovery_ranking(paper_setups):
    """Table V's kidnapped column on 5 simulated minutes (10 kidnappings): with the
    paper's reseeding, All's mean error is at most a third of None's (the issue's
    check; the reference run has 16.6 against 105.4 cm)."""
    setup = paper_setups["paper"]
    none = ex.run_recovery(setup, "none", "kidnap", 4, 300.0)["position"]
    all_ = ex.run_recovery(setup, "all", "kidnap", 4, 300.0)["position"]
    assert sum(all_) / len(all_) <= sum(none) / len(none) / 3


def test_the_pool_ends_on_terminate_whatever_sigterm_handler_the_parent_holds():
    """Workers are forked: without the initializer's reset they inherit a Python SIGTERM
    handler (a runtime's, say), and a worker that terminate() must kill (busy, or blocked on
    the queue's lock, which terminate() takes and keeps) survives and hangs its join."""
    import os
    import signal
    import threading
    import time
    from multiprocessing import active_children, get_all_start_methods, get_context

    from tools.commands.experiment_cmd import _init

    if "fork" not in get_all_start_methods():
        pytest.skip("the hang needs fork")
    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        pool = get_context("fork").Pool(2, initializer=_init, initargs=({},))
        assert pool.map(abs, [-1, -2]) == [1, 2]  # both workers started
        pool.apply_async(time.sleep, (60,))  # one busy: only SIGTERM ends it
        time.sleep(0.5)
        ending = threading.Thread(target=pool.terminate, daemon=True)
        ending.start()
        ending.join(10)
        hung = ending.is_alive()
        while ending.is_alive():  # end the test: kill whatever the pool still has (it may have replaced workers)
            for child in active_children():
                os.kill(child.pid, signal.SIGKILL)
            ending.join(0.5)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert not hung, "a worker outlived Pool.terminate()"
