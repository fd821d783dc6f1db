"""`legged-mcl deploy bundle`: everything a robot with Python and no network needs.

OUT/
  manifest.json   code version, every file's SHA-256, the calibration's provenance,
                  the self-benchmark measured here (onboard.deploy.manifest)
  install.py      `python3 install.py --prefix DIR`: the installer, run from the
                  project's wheel (standard library only until the venv exists)
  README.txt      the commands, in order
  wheels/         the project's wheel and numpy, pyserial, pyzmq, msgpack for the
                  target (`pip download --only-binary=:all: --platform TAG`): the
                  versions installed here when the target has them, else the newest it has
  robot/          robot.toml (the effective config, every file it names beside it),
                  field.toml, calibration.toml, the colour table, the map
  bench/bench.log a few seconds of the simulator with this robot's field, camera and
                  particles, rendered frames included: `deploy check`'s self-benchmark input
Every file is loaded and validated as the robot will load it before the bundle
exists; it is built in a hidden folder beside OUT and renamed into place, so a
failed bundle leaves nothing, and an existing OUT is replaced only with --force.
"""

import dataclasses
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

from onboard import __version__
from onboard.deploy.benchmark import bench_robot, self_benchmark, verdict
from onboard.deploy.manifest import FORMAT, FORMAT_VERSION, MANIFEST, describe_files, file_sha256, verify_files
from onboard.deploy.robot_files import load_files
from onboard.errors import DeployError
from onboard.landmarks.distance_correction import calibration_from_dict
from onboard.landmarks.field import load_field
from onboard.laser.map_files import read_map_yaml
from onboard.resources import resolve
from onboard.runtime.config import load_robot_config
from onboard.runtime.launcher import Launch, build
from onboard.runtime.settings import plain
from onboard.tomlconf import dumps, read_toml
from onboard.vision.colour_table import load_colour_table

ROOT = Path(__file__).resolve().parents[2]  # the project's source tree (its wheel is built from it)
LIBRARIES = ("numpy", "pyserial", "pyzmq", "msgpack")  # the robot's four (pyproject's dependencies)
BENCH_SECONDS = 4.0  # of simulated input for the self-benchmark (120 frames at 30 Hz: 12 MB)

INSTALLER = '''#!/usr/bin/env python3
"""Install this bundle offline: python3 install.py --prefix /opt/legged-mcl (docs/deploy.md)."""
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "wheels" / "{wheel}"))  # the installer runs from the project's own wheel
from onboard.deploy.cli import main  # noqa: E402

sys.exit(main(["install", "--bundle", str(HERE), *sys.argv[1:]], prog="install.py"))
'''

README = """legged-mcl {version} bundle for robot {robot} ({platform}), made {created}

On the robot (Python {python}, no network needed):
  python3 install.py --prefix /opt/legged-mcl
  /opt/legged-mcl/current/venv/bin/legged-mcl deploy check --prefix /opt/legged-mcl
  sudo sh -c 'systemctl link /opt/legged-mcl/legged-mcl.service && systemctl enable --now legged-mcl.service'
Step by step, and what check prints: docs/deploy.md in the project.
"""


def make_bundle(robot, out, calibration, field=None, colours=None, map_yaml=None, platforms=(), python=None,
                force=False, bench_seconds=BENCH_SECONDS, sources=(), report=print):
    """Build the bundle in OUT; returns its manifest."""
    out = Path(out).absolute()
    if out.exists() and not force:
        raise DeployError(f"{out}: exists; give --force to replace it")
    python = python or f"{sys.version_info.major}.{sys.version_info.minor}"
    staging = out.with_name(f".{out.name}.partial-{os.getpid()}")
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    try:
        manifest = _build(Path(resolve("configs", robot)), staging, calibration, field, colours, map_yaml,
                          list(platforms), python, bench_seconds, list(sources), report)
        _move_into_place(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return manifest


def _build(robot_path, folder, calibration, field, colours, map_yaml, platforms, python, bench_seconds, index, report):
    robot = load_robot_config(robot_path)
    rt = robot.runtime
    sources = {"robot": robot_path}
    field_path = resolve("fields", field or rt.field)
    load_field(field_path)
    sources["field"] = field_path
    if not calibration:
        raise DeployError("--calibration is required: a robot without its distance calibration localizes worse")
    cal_file = read_toml(calibration)  # read once: validated here, its provenance into the manifest
    cal = calibration_from_dict(cal_file, str(calibration))
    sources["calibration"] = Path(calibration)
    table = colours or rt.colour_table or None
    if table:
        load_colour_table(table)
        sources["colour_table"] = Path(table)
    robot_dir = folder / "robot"
    robot_dir.mkdir()
    names = {"field": "field.toml", "calibration": "calibration.toml", "colour_table": "colours.msgpack"}
    for kind, src in sources.items():
        if kind != "robot":
            shutil.copyfile(src, robot_dir / names[kind])
    map_rel = None
    if map_yaml:
        map_rel = _copy_map(Path(resolve("maps", map_yaml)), robot_dir / "map")
        sources["map"] = Path(resolve("maps", map_yaml))
    effective = dataclasses.replace(rt, field=names["field"], calibration=names["calibration"],
                                    colour_table=names["colour_table"] if table else "")
    robot = dataclasses.replace(robot, runtime=effective)
    comment = (f"legged-mcl {__version__}: the effective config of {robot_path.name}, written by `deploy bundle`.\n"
               "Files it names are beside it.")
    (robot_dir / "robot.toml").write_text(dumps(plain(robot), comment))
    report(f"robot files: {', '.join(f'{k} {v}' for k, v in sources.items())}")
    load_files(robot_dir / "robot.toml", str(folder / map_rel) if map_rel else None)  # as the robot will load them

    wheels = folder / "wheels"
    wheel = _project_wheel(wheels, report)
    versions = _library_wheels(wheels, platforms, python, index, report)

    bench_dir = folder / "bench"
    bench_dir.mkdir()
    report(f"recording {bench_seconds:g} s of the simulator for the self-benchmark")
    _record_bench(robot_dir / "robot.toml", bench_dir / "bench.log", folder / map_rel if map_rel else None,
                  bench_seconds)
    budget = self_benchmark(robot_dir / "robot.toml", bench_dir / "bench.log",
                            str(folder / map_rel) if map_rel else None)
    level, detail = verdict(budget)
    report(f"self-benchmark here ({budget['cpu']}): {detail}")
    if level != "PASS":  # a laptop is rarely slower than the robot: there it will not be better
        report(f"warning: the self-benchmark is {level} here, over the robot's cycle budget "
               f"({budget['cycle_budget']:g} of the frame): `deploy check` on the robot will say the same or worse")

    (folder / "install.py").write_text(INSTALLER.format(wheel=wheel.name))
    code = _code_version()
    if code["dirty"]:
        report(f"warning: {ROOT} has uncommitted changes: the bundle's code is {code['describe']}, not a commit")
    created = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    target = ", ".join(platforms) if platforms else f"this machine's ({platform.machine()})"
    (folder / "README.txt").write_text(README.format(version=__version__, robot=robot_path.stem, platform=target,
                                                     created=created, python=python))
    files = [str(p.relative_to(folder)) for p in sorted(folder.rglob("*")) if p.is_file()]
    manifest = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "created": created,
        "package": {"name": "legged-mcl", "version": __version__, "wheel": f"wheels/{wheel.name}"},
        "code": code,
        "target": {"platform": platforms or "native", "python": python, "built_on": f"{platform.system()} "
                   f"{platform.machine()}, Python {platform.python_version()}"},
        "requirements": versions,
        "robot": {"name": robot_path.stem, "config": "robot/robot.toml", "map": map_rel,
                  "sources": {k: {"path": str(Path(v).absolute()), "sha256": file_sha256(v)} for k, v in sources.items()}},
        "calibration": {"file": "robot/calibration.toml", "polynomials": cal.to_dict(),
                        "provenance": cal_file.get("provenance"), "statistics": cal_file.get("statistics")},
        "bench": {"log": "bench/bench.log", "seconds": bench_seconds},
        "budget": budget,
        "files": describe_files(folder, files),
    }
    if manifest["calibration"]["provenance"] is None:
        report(f"warning: {calibration} has no [provenance] table: the manifest cannot say where it came from")
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    problems = verify_files(folder, manifest)
    if problems:  # a disk that does not give back what it was given
        raise DeployError(problems[0])
    return manifest


def _copy_map(yaml_path, into):
    """The map's YAML and its image into `into`; the YAML's path relative to the bundle."""
    meta = read_map_yaml(yaml_path)
    image = str(meta.get("image", ""))
    if not image or "/" in image or image.startswith("."):
        raise DeployError(f"{yaml_path}: its image '{image}' must be a file beside it for the bundle to carry it")
    into.mkdir()
    shutil.copyfile(yaml_path, into / yaml_path.name)
    shutil.copyfile(yaml_path.parent / image, into / image)
    return f"robot/map/{yaml_path.name}"


def _pip(args, what):
    res = subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True, timeout=1800)
    if res.returncode != 0:
        lines = [ln for ln in (res.stderr + res.stdout).splitlines() if ln.strip() and not ln.startswith("WARNING")]
        raise DeployError(f"{what}: {lines[-1] if lines else f'pip exit {res.returncode}'}")


def _project_wheel(wheels, report):
    if not (ROOT / "pyproject.toml").exists():
        raise DeployError(f"{ROOT}: not the project's source tree; `deploy bundle` builds the wheel from a git clone")
    report(f"building the project's wheel from {ROOT}")
    with tempfile.TemporaryDirectory(prefix="legged-mcl-src-") as tmp:
        source = _source_copy(Path(tmp) / "src")
        _pip(["wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(source)],
             "building the project's wheel")
    found = sorted(wheels.glob("legged_mcl-*.whl"))
    if len(found) != 1:
        raise DeployError(f"building the project's wheel gave {len(found)} wheels")
    return found[0]


def _source_copy(into):
    """The files of the source tree a wheel is built from: git's tracked and unignored
    ones (a build/ folder of an earlier build could bring back deleted modules)."""
    try:
        res = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                             capture_output=True, timeout=60)
    except OSError:
        res = None
    if res is None or res.returncode != 0:
        names = [str(p.relative_to(ROOT)) for pkg in ("onboard", "hal", "calib", "tools") for p in (ROOT / pkg).rglob("*")
                 if p.is_file() and "__pycache__" not in p.parts] + ["pyproject.toml", "README.md"]
    else:
        names = [n for n in res.stdout.decode().split("\0") if n]
    for name in names:
        src = ROOT / name
        if src.is_file():  # (a file deleted but not yet committed is listed, and absent)
            (into / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, into / name)
    return into


def _requirement(name):
    """The range pyproject.toml gives a library (from this installation's metadata)."""
    for req in metadata.requires("legged-mcl") or ():
        head = req.split(";")[0].strip()
        if head.lower().startswith(name.lower()) and "extra ==" not in req:
            return head.replace(" ", "")
    return name


def _library_wheels(wheels, platforms, python, index, report):
    """The four libraries' wheels for the target; {name: version bundled}. `index`:
    pip's own options for where to look (--index-url, --find-links, --no-index)."""
    target = list(index)
    for tag in platforms:
        target += ["--platform", tag]
    if platforms or python != f"{sys.version_info.major}.{sys.version_info.minor}":
        abi = "cp" + python.replace(".", "")
        target += ["--python-version", python, "--implementation", "cp", "--abi", abi]
    versions = {}
    for name in LIBRARIES:
        before = set(wheels.iterdir())
        base = ["download", "-q", "--no-deps", "--only-binary=:all:", "-d", str(wheels), *target]
        try:
            here = metadata.version(name)
        except metadata.PackageNotFoundError:
            here = None
        try:
            if here is None:
                raise DeployError("not installed here")
            _pip([*base, f"{name}=={here}"], name)
        except DeployError:
            spec = _requirement(name)
            _pip([*base, spec], f"{name} for {', '.join(platforms) or 'this machine'}")
            report(f"{name} {here} has no wheel for {', '.join(platforms) or 'this machine'}: took the newest "
                   f"that has one ({spec})")
        new = [p for p in set(wheels.iterdir()) - before if p.suffix == ".whl"]
        if len(new) != 1:
            raise DeployError(f"{name}: pip download gave {len(new)} wheels")
        versions[name] = new[0].name.split("-")[1]
        report(f"wheel {new[0].name}")
    return versions


def _record_bench(config, log, map_yaml, seconds):
    """`seconds` of the simulator through the runtime, recorded (frames, or scans in the map)."""
    robot = bench_robot(load_robot_config(config))
    if map_yaml is None:
        hal, task = "sim://?seed=1&camera=frames", robot.runtime.task
    else:
        hal, task = f"sim://?map={map_yaml}&seed=1", "patrol"
    launch = Launch(robot=robot, robot_given=True, hal=hal, task=task, telemetry="none", record=str(log), fast=True,
                    map=str(map_yaml) if map_yaml else None)
    runtime, _ = build(launch)
    try:
        runtime.run(int(round(seconds * runtime.cfg.rate)))
    finally:
        runtime.close()


def _code_version():
    def git(*args):
        res = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
        return res.stdout.strip() if res.returncode == 0 else None

    try:
        commit = git("rev-parse", "HEAD")
    except OSError:
        commit = None
    if commit is None:
        return {"commit": None, "describe": f"legged-mcl {__version__} (not a git checkout)", "dirty": None}
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    return {"commit": commit, "describe": git("describe", "--always", "--dirty", "--tags"), "dirty": dirty}


def _move_into_place(staging, out):
    if out.exists():  # --force: the old bundle goes only once the new one is complete
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.rename(out, old)
        os.rename(staging, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(staging, out)
