"""A wheel built from a clean clone, installed (not editable) into a fresh venv,
finds its shipped fields, configs, maps and colour table: the demo and the laser
robot run from another directory."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, cwd, timeout=300):
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))}:\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    return res.stdout


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git for the clean clone")
def test_a_wheel_from_a_clean_clone_runs_from_anywhere(tmp_path):
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", str(ROOT), str(clone)], tmp_path)  # what is committed, nothing else
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist"),
          str(clone)], tmp_path)
    wheel = next((tmp_path / "dist").glob("legged_mcl-*.whl"))
    venv = tmp_path / "venv"
    # the robot's libraries (numpy, pyzmq...) come from this interpreter's site-packages; legged-mcl from the wheel
    _run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], tmp_path)
    python = venv / "bin" / "python"
    _run([python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = _run([python, "-c", "import onboard, tools; print(onboard.__file__, tools.__file__)"], elsewhere)
    assert str(venv) in where and str(ROOT) not in where, where  # the installed copy, not the checkout
    exe = venv / "bin" / "legged-mcl"
    out = _run([exe, "demo", "--seconds", "5"], elsewhere)
    assert "done: 5 s simulated" in out
    out = _run([exe, "run", "--hal", "sim://?map=corridor&seed=1", "--task", "patrol", "--seconds", "3", "--fast",
                "--telemetry", "none", "--quiet", "--record", "laser.log"], elsewhere)
    assert "bad records 0" in out
    out = _run([exe, "replay", "laser.log", "--verify"], elsewhere)
    assert "estimates match" in out
    out = _run([python, "-m", "onboard", "--config", "ers7", "--hal", "sim://?seed=1", "--seconds", "1", "--fast",
                "--telemetry", "none", "--quiet"], elsewhere)
    assert "bad records 0" in out
