"""Deploying on a robot, end to end as a user does it: a bundle for this machine,
installed offline (`pip --no-index`) into a fresh venv without the tools extras,
`deploy check` against the fake controller on a pseudo-terminal, the loop run for
10 s as its service would run it (no off-board module imported); a bundle for a
foreign platform; bad bundles refused with one line naming the file."""

import json
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

from fake_systemd import FakeServiceManager
from onboard.logs.log_format import LogReader

OFF_BOARD = ("tools", "scipy", "matplotlib", "tqdm", "mcap", "calib", "hal.sim")


def _cli(*args, cwd=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "tools.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


@pytest.fixture(scope="module")
def robot_files(tmp_path_factory, calibration):
    folder = tmp_path_factory.mktemp("robot")
    cal = folder / "venue-cal.toml"
    cal.write_text(calibration.to_toml() + '\n[provenance]\nsource = "simulator"\nmade = "tests/conftest.py"\n')
    link = folder / "ttyCONTROLLER"  # the fake controller's pty, as udev's by-id link names a real adapter
    robot = folder / "robot.toml"
    robot.write_text(f'[filter]\nparticles = 300\n\n[runtime]\nhal = "serial://{link}"\nrecord_runs = true\n'
                     f'recordings_budget_mb = 50.0\nwatchdog = 1.0\ntelemetry = "tcp://127.0.0.1:*"\n')
    return folder, robot, cal, link


@pytest.fixture(scope="module")
def bundle(tmp_path_factory, robot_files):
    _, robot, cal, _ = robot_files
    out = tmp_path_factory.mktemp("bundles") / "robot-bundle"
    res = _cli("deploy", "bundle", "--robot", robot, "--calibration", cal, "--out", out, "--bench-seconds", 2)
    assert res.returncode == 0, res.stderr + res.stdout
    assert re.search(r"bundle .*: 1\d files, [23]\d\.\d MB", res.stdout), res.stdout
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory, bundle):
    prefix = tmp_path_factory.mktemp("opt") / "legged-mcl"
    res = subprocess.run([sys.executable, bundle / "install.py", "--prefix", prefix], capture_output=True, text=True,
                         timeout=600, cwd=tmp_path_factory.mktemp("elsewhere"))
    assert res.returncode == 0, res.stderr + res.stdout
    return prefix


@pytest.fixture()
def controller(robot_files):
    folder, _, _, link = robot_files
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "fake-controller", "--seed", "4", "--link", str(link)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "fake controller on" in proc.stdout.readline()
    yield link
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10)


def test_the_bundle_carries_what_the_robot_needs(bundle, robot_files):
    manifest = json.loads((bundle / "manifest.json").read_text())
    wheels = sorted(p.name.split("-")[0] for p in (bundle / "wheels").glob("*.whl"))
    assert wheels == ["legged_mcl", "msgpack", "numpy", "pyserial", "pyzmq"]
    assert set(manifest["requirements"]) == {"numpy", "pyserial", "pyzmq", "msgpack"}
    listed = set(manifest["files"])
    on_disk = {str(p.relative_to(bundle)) for p in bundle.rglob("*") if p.is_file()} - {"manifest.json"}
    assert listed == on_disk
    assert manifest["calibration"]["provenance"] == {"source": "simulator", "made": "tests/conftest.py"}
    assert manifest["code"]["commit"] and manifest["package"]["version"]
    budget = manifest["budget"]
    assert budget["particles"] == 300 and budget["frames"] > 0 and 0 < budget["total_ms_median"] < budget["period_ms"]
    robot = (bundle / "robot" / "robot.toml").read_text()
    assert 'calibration = "calibration.toml"' in robot and "particles = 300" in robot


def test_install_check_and_ten_seconds_of_the_service(installed, controller, tmp_path):
    venv = installed / "current" / "venv"
    res = subprocess.run([venv / "bin" / "python", "-c", "import scipy"], capture_output=True)
    assert res.returncode != 0  # a venv with the robot's four libraries, no tools extras

    res = subprocess.run([venv / "bin" / "legged-mcl", "deploy", "check", "--prefix", installed],
                         capture_output=True, text=True, timeout=300)
    lines = res.stdout.splitlines()
    assert res.returncode == 0, res.stdout + res.stderr
    assert all(ln.split()[0] in ("PASS", "WARN", "FAIL", "(when", "legged-mcl") for ln in lines), lines
    found = {ln.split(":")[0].split(None, 1)[1]: ln.split()[0] for ln in lines if ln.startswith(("PASS", "WARN", "FAIL"))}
    for name in ("python", "numpy", "pyserial", "pyzmq", "msgpack", "BLAS threads", "manifest", "robot files", "clock",
                 "recordings", "serial device", "hal", "camera", "self-benchmark"):
        assert found.get(name) == "PASS", (name, res.stdout)

    # the loop as the unit starts it (ExecStart, WorkingDirectory), under a fake service manager
    unit = (installed / "legged-mcl.service").read_text()
    exec_start = next(ln for ln in unit.splitlines() if ln.startswith("ExecStart=")).split("=", 1)[1].split()
    assert exec_start[0] == str(installed / "current" / "venv" / "bin" / "python")
    mgr = FakeServiceManager(tmp_path, watchdog_sec=1.0)
    try:
        # ExecStart's own command, run by a wrapper that writes every module it imported when it exits
        audit = tmp_path / "modules.txt"
        wrapper = (f"import atexit, runpy, sys\n"
                   f"atexit.register(lambda: open({str(audit)!r}, 'w').write('\\n'.join(sorted(sys.modules))))\n"
                   f"sys.argv = ['onboard', *{exec_start[3:]!r}]\n"
                   f"runpy.run_module('onboard', run_name='__main__', alter_sys=True)\n")
        mgr.start([exec_start[0], "-c", wrapper], cwd=installed, restart=False)
        assert mgr.wait_for(1, "READY", 60)
        time.sleep(10)
        mgr.process.send_signal(signal.SIGTERM)
        out, err = mgr.process.communicate(timeout=30)
        time.sleep(0.2)
    finally:
        mgr.stop()
    assert mgr.process.returncode == 0, err[-2000:]
    assert len(mgr.of_start(1, "WATCHDOG")) >= 18 and mgr.of_start(1, "STOPPING")
    imported = set(audit.read_text().split())
    assert "onboard.runtime.loop" in imported and "hal.devices.serial_backend" in imported
    assert not [m for m in imported if m.split(".")[0] in OFF_BOARD or m.startswith(OFF_BOARD)]
    assert "bad records 0" in out and "outages 0," in out, out
    logs = list((installed / "recordings").glob("run-*.log"))
    assert len(logs) == 1
    records = list(LogReader(str(logs[0])))
    assert records[-1]["type"] == "recording" and sum(r["type"] == "odometry" for r in records) > 250


def test_check_fails_on_an_altered_release(installed, tmp_path):
    release = installed / "current"
    cal = release / "robot" / "calibration.toml"
    original = cal.read_bytes()
    try:
        cal.write_bytes(original + b"\n# edited on the robot\n")
        res = subprocess.run([release / "venv" / "bin" / "legged-mcl", "deploy", "check", "--prefix", installed,
                              "--no-bench", "--hal", "sim://", "--listen", "0.5"], capture_output=True, text=True,
                             timeout=120)
    finally:
        cal.write_bytes(original)
    assert res.returncode == 1
    assert re.search(r"^FAIL  manifest: 1 of \d+ files differ: .*calibration.toml: \d+ bytes, the manifest says",
                     res.stdout, re.M), res.stdout


def test_a_bundle_for_a_foreign_platform(tmp_path, robot_files):
    _, robot, cal, _ = robot_files
    out = tmp_path / "arm"
    res = _cli("deploy", "bundle", "--robot", robot, "--calibration", cal, "--out", out, "--platform",
               "manylinux2014_aarch64", "--python", "3.11", "--bench-seconds", 0.5)
    assert res.returncode == 0, res.stderr + res.stdout
    names = [p.name for p in (out / "wheels").glob("*.whl")]
    assert len(names) == 5 and all("aarch64" in n or n.endswith("none-any.whl") for n in names), names
    assert any(n.startswith("numpy-") and "aarch64" in n for n in names)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["target"]["platform"] == ["manylinux2014_aarch64"] and manifest["target"]["python"] == "3.11"


def test_an_offline_laptop_bundles_from_wheels_it_has(tmp_path, bundle, robot_files):
    _, robot, cal, _ = robot_files
    out = tmp_path / "offline"
    res = _cli("deploy", "bundle", "--robot", robot, "--calibration", cal, "--out", out, "--no-index",
               "--find-links", bundle / "wheels", "--bench-seconds", 0.5)
    assert res.returncode == 0, res.stderr + res.stdout
    theirs = sorted(p.name for p in (bundle / "wheels").glob("*.whl") if not p.name.startswith("legged_mcl"))
    assert sorted(p.name for p in (out / "wheels").glob("*.whl") if not p.name.startswith("legged_mcl")) == theirs
    res = _cli("deploy", "bundle", "--robot", robot, "--calibration", cal, "--out", tmp_path / "none", "--no-index",
               "--find-links", tmp_path / "empty-folder", "--bench-seconds", 0.5)
    assert res.returncode == 2 and "numpy for this machine: " in res.stderr and not (tmp_path / "none").exists()


# -- bad bundles: one line naming the file, and nothing the user had is lost ------------------

def _damaged(bundle, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(bundle, copy)
    return copy


def _install(bundle, prefix):
    return subprocess.run([sys.executable, bundle / "install.py", "--prefix", prefix], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("damage, message", [
    ("missing", r"wheels/pyserial-3\.5-py2\.py3-none-any\.whl: missing \(listed in the manifest\)"),
    ("corrupt", r"robot/robot\.toml: SHA-256 differs from the manifest"),
    ("truncated", r"bench/bench\.log: \d+ bytes, the manifest says \d+"),
    ("manifest", r"manifest\.json: not valid JSON"),
])
def test_install_refuses_a_damaged_bundle(bundle, installed, tmp_path, damage, message):
    copy = _damaged(bundle, tmp_path)
    if damage == "missing":
        next((copy / "wheels").glob("pyserial-*.whl")).unlink()
    elif damage == "corrupt":
        text = (copy / "robot" / "robot.toml").read_text()
        (copy / "robot" / "robot.toml").write_text(text.replace("particles = 300", "particles = 900"))
    elif damage == "truncated":
        with open(copy / "bench" / "bench.log", "r+b") as f:
            f.truncate(1000)
    else:
        (copy / "manifest.json").write_text((copy / "manifest.json").read_text()[:-50])
    before = (installed / "current").resolve()
    res = _install(copy, installed)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("install: error: ") and re.search(message, lines[0]), res.stderr
    assert (installed / "current").resolve() == before  # the running release untouched


@pytest.mark.parametrize("content, message", [
    ("[calibration]\ncoefficients = [0.0, 1.0]\n", r"venue-bad\.toml: \[calibration\]\.valid_range must be"),
    ("[calibration]\ncoefficients = [3.0, -0.5]\nvalid_range = [0.3, 5.0]\n", r"venue-bad\.toml: .*decreas"),
    ("not toml [", r"venue-bad\.toml: invalid TOML"),
])
def test_bundle_refuses_a_calibration_that_does_not_validate(tmp_path, robot_files, content, message):
    _, robot, _, _ = robot_files
    bad = tmp_path / "venue-bad.toml"
    bad.write_text(content)
    out = tmp_path / "never"
    res = _cli("deploy", "bundle", "--robot", robot, "--calibration", bad, "--out", out)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert re.search(message, res.stderr), res.stderr
    assert not out.exists() and not list(tmp_path.glob(".never*"))  # nothing half-made left behind


def test_bundle_never_replaces_an_existing_folder_without_force(tmp_path, robot_files):
    _, robot, cal, _ = robot_files
    out = tmp_path / "mine"
    out.mkdir()
    (out / "keep.txt").write_text("the user's")
    res = _cli("deploy", "bundle", "--robot", robot, "--calibration", cal, "--out", out)
    assert res.returncode == 2 and "exists; give --force" in res.stderr
    assert (out / "keep.txt").read_text() == "the user's"


def test_the_unit_carries_the_robot_configs_scheduling_and_verifies(tmp_path):
    import dataclasses

    from onboard.deploy.systemd_unit import systemd_unit
    from onboard.errors import DeployError
    from onboard.runtime.config import load_robot_config

    robot = load_robot_config("ers7")
    robot = dataclasses.replace(robot, runtime=dataclasses.replace(robot.runtime, cpu_affinity=(1,), nice=-5,
                                                                   realtime_priority=20, watchdog=3.0))
    unit = systemd_unit(tmp_path, robot, "legged-mcl (test)", user="robot")
    for line in ("Type=notify", "WatchdogSec=3", "Restart=on-failure", "CPUAffinity=1", "Nice=-5",
                 "CPUSchedulingPolicy=fifo", "CPUSchedulingPriority=20", "User=robot", f"WorkingDirectory={tmp_path}",
                 "Environment=OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONUNBUFFERED=1"):
        assert line in unit.splitlines(), line
    plain = systemd_unit(tmp_path, load_robot_config("ers7"), "x")
    assert "Nice=" not in plain and "CPUAffinity" not in plain and "CPUScheduling" not in plain
    with pytest.raises(DeployError, match="may use letters, digits"):
        systemd_unit(tmp_path / "a b", robot, "x")
    analyze = shutil.which("systemd-analyze")
    if analyze:  # the unit as systemd reads it (ExecStart's program must exist)
        python = tmp_path / "current" / "venv" / "bin" / "python"
        python.parent.mkdir(parents=True)
        python.symlink_to(sys.executable)
        (tmp_path / "legged-mcl.service").write_text(unit.replace("User=robot\n", ""))
        res = subprocess.run([analyze, "verify", str(tmp_path / "legged-mcl.service")], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr


def test_the_bundle_warns_when_its_own_self_benchmark_is_over_the_budget(tmp_path, bundle, robot_files):
    """12.5 ms against 8.33 passed silently: the laptop is rarely slower than the robot."""
    folder, robot, cal, _ = robot_files
    tight = folder / "tight.toml"
    tight.write_text(robot.read_text().replace("[runtime]\n", "[runtime]\ncycle_budget = 0.001\n"))
    res = _cli("deploy", "bundle", "--robot", tight, "--calibration", cal, "--out", tmp_path / "b", "--no-index",
               "--find-links", bundle / "wheels", "--bench-seconds", 0.5)
    assert res.returncode == 0, res.stderr + res.stdout
    out = res.stdout + res.stderr
    assert "warning: the self-benchmark is WARN here, over the robot's cycle budget (0.001 of the frame)" in out, out
