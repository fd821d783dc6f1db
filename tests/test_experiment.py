"""`legged-mcl experiment`: plan, determinism, and an end-to-end quick run."""

import json

import pytest

from tools import experiments as ex
from tools.cli import main
from tools.experiment_cmd import RECOVERY_CONDITIONS, plan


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
    from hal.simulator import SimConfig
    from onboard.behaviour import BehaviourConfig
    from onboard.config import FilterConfig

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
