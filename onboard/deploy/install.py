"""`legged-mcl deploy install --prefix DIR`: install a bundle offline, and its service.

Under DIR:
  releases/<version>-<id>/  one per bundle installed: venv/ (the wheels, installed with
                            `pip --no-index`), robot/, bench/, manifest.json, installed.json
  current -> releases/...   the release the service runs: switched atomically, last
  recordings/               the service's recordings, kept across releases
  legged-mcl.service        the systemd unit (onboard.deploy.systemd_unit); also written
                            into --unit-dir (e.g. /etc/systemd/system) when given
A failed install leaves `current`, the unit and the recordings as they were; the
`keep` newest releases stay for a rollback (`ln -sfn releases/OLD current`).
On a robot without the `legged-mcl` command, the bundle's `install.py` runs this.
"""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from onboard.deploy.manifest import MANIFEST, read_manifest, verify_files
from onboard.deploy.systemd_unit import UNIT_NAME, unit_word
from onboard.errors import DeployError

INSTALLED = "installed.json"  # written last into a release: its absence marks an unfinished one
COPIED = ("robot", "bench")  # the bundle's folders a release keeps


def release_id(bundle) -> str:
    """<version>-<first 12 hex of the manifest's SHA-256>: one bundle, one release."""
    raw = (Path(bundle) / MANIFEST).read_bytes()
    version = json.loads(raw).get("package", {}).get("version", "0")
    return f"{version}-{hashlib.sha256(raw).hexdigest()[:12]}"


def install(bundle, prefix, python=None, unit_dir=None, user=None, keep=3, report=print) -> Path:
    """Install `bundle` under `prefix`; returns the release's folder. This part needs the
    standard library only (the robot's own Python may have no numpy); what needs the
    robot's libraries (validating its files) runs in the new release's venv (`activate`)."""
    bundle, prefix = Path(bundle).absolute(), Path(prefix).absolute()
    unit_word(str(prefix))  # a path the unit can name as it is
    if user:
        unit_word(user)
    manifest = read_manifest(bundle)
    problems = verify_files(bundle, manifest)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise DeployError(f"{problems[0]}{more}: the bundle is damaged; copy it again")
    wheel = bundle / str(manifest.get("package", {}).get("wheel", ""))
    if not wheel.is_file():
        raise DeployError(f"{bundle / MANIFEST}: names no project wheel that is in the bundle")

    releases = prefix / "releases"
    release = releases / release_id(bundle)
    releases.mkdir(parents=True, exist_ok=True)
    if release.exists() and not (release / INSTALLED).exists():
        report(f"removing the unfinished install {release}")
        shutil.rmtree(release)
    if release.exists():
        report(f"{release}: already installed; switching to it")
    else:
        _build_release(bundle, manifest, wheel, release, python or sys.executable, report)
    cmd = [str(release / "venv" / "bin" / "python"), "-m", "onboard.deploy", "activate", "--prefix", str(prefix),
           "--release", str(release), "--keep", str(keep)]
    cmd += ["--unit-dir", str(Path(unit_dir).absolute())] if unit_dir else []
    cmd += ["--user", user] if user else []
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    for line in lines:
        report(line)
    if res.returncode != 0:
        errors = [ln for ln in res.stderr.splitlines() if ln.strip()]
        raise DeployError(errors[-1].removeprefix("activate: error: ") if errors else
                          f"{release}: the release did not activate (exit {res.returncode})")
    return release


def activate(release, prefix, unit_dir=None, user=None, keep=3, report=print):
    """In the release's own venv: its robot files validated as the runtime loads them,
    the recordings folder and the unit written, then `current` switched to it."""
    release, prefix = Path(release), Path(prefix)
    manifest = read_manifest(release)
    from onboard.deploy.robot_files import load_robot_files  # numpy: only in the venv
    from onboard.deploy.systemd_unit import systemd_unit

    robot, _, loaded = load_robot_files(release, manifest)
    report("robot files load: " + "; ".join(loaded))
    if not (release / INSTALLED).exists():
        record = {"installed": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "python": sys.version.split()[0],
                  "executable": sys.executable}
        _write_atomically(release / INSTALLED, json.dumps(record, indent=1) + "\n")
    recordings = Path(robot.runtime.recordings)
    recordings = recordings if recordings.is_absolute() else prefix / recordings
    recordings.mkdir(parents=True, exist_ok=True)
    if user and os.geteuid() == 0:
        shutil.chown(recordings, user=user)
    map_yaml = manifest.get("robot", {}).get("map") or None
    robot_name = manifest.get("robot", {}).get("name", "robot")
    unit = systemd_unit(prefix, robot, f"legged-mcl on-board localization ({robot_name})", map_yaml, user)
    _write_atomically(prefix / UNIT_NAME, unit)
    if unit_dir:
        _write_atomically(Path(unit_dir) / UNIT_NAME, unit)
    _switch(prefix / "current", release)
    _prune(prefix / "releases", release, keep, report)
    report(f"installed legged-mcl {manifest.get('package', {}).get('version', '?')} "
           f"({manifest.get('code', {}).get('describe', '?')}) in {release}; {prefix / 'current'} -> it")
    report(f"recordings: {recordings}; unit: {prefix / UNIT_NAME}" +
           (f" (and {Path(unit_dir) / UNIT_NAME})" if unit_dir else ""))
    report(f"next: {prefix}/current/venv/bin/legged-mcl deploy check --prefix {prefix}")
    enable = f"systemctl link {prefix / UNIT_NAME} && " if not unit_dir else "systemctl daemon-reload && "
    report(f"then: sudo sh -c '{enable}systemctl enable --now {UNIT_NAME}'")


def _build_release(bundle, manifest, wheel, release, python, report):
    venv = release / "venv"
    report(f"creating {venv} with {python}")
    _run([python, "-m", "venv", str(venv)], "python -m venv",
         hint="on Debian or Ubuntu: apt install python3-venv")
    report(f"installing {wheel.name} and its libraries from {bundle / 'wheels'} (offline)")
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "--no-index", "--find-links", str(bundle / "wheels"),
          "--no-cache-dir", "--disable-pip-version-check", "-q", str(wheel)], "pip install",
         hint="the bundle's wheels are not for this machine: bundle with --platform for it")
    for folder in COPIED:
        if (bundle / folder).is_dir():
            shutil.copytree(bundle / folder, release / folder)
    shutil.copy2(bundle / MANIFEST, release / MANIFEST)
    problems = verify_files(release, manifest, under=COPIED)
    if problems:
        raise DeployError(f"{problems[0]}: the copy differs from the bundle (a failing disk?)")


def _run(cmd, what, hint):
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    except OSError as e:
        raise DeployError(f"{what}: cannot run {cmd[0]}: {e.strerror}") from None
    if res.returncode != 0:
        lines = [ln for ln in (res.stderr + res.stdout).splitlines() if ln.strip()]
        raise DeployError(f"{what} failed: {lines[-1] if lines else f'exit {res.returncode}'} ({hint})")


def _write_atomically(path, text):
    path = Path(path)
    tmp = path.with_name(f".{path.name}.new")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _switch(link, target):
    """`link` -> `target`, replaced in one rename (never missing, never half-made)."""
    tmp = link.with_name(f".{link.name}.new")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(os.path.relpath(target, link.parent), tmp)
    os.replace(tmp, link)


def _prune(releases, current, keep, report):
    """Remove all but the `keep` newest finished releases (never `current`)."""
    done = sorted((r for r in releases.iterdir() if (r / INSTALLED).exists() and r != current),
                  key=lambda r: (r / INSTALLED).stat().st_mtime, reverse=True)
    for old in done[max(keep - 1, 0):]:
        report(f"removing the old release {old.name}")
        shutil.rmtree(old, ignore_errors=True)


def add_arguments(p):
    p.add_argument("--prefix", required=True, metavar="DIR", help="where to install (e.g. /opt/legged-mcl)")
    p.add_argument("--bundle", metavar="DIR", default=".", help="the bundle (default: the bundle's install.py's own "
                                                                "folder, else .)")
    p.add_argument("--python", metavar="PATH", help="the Python the venv is made with (default: this one)")
    p.add_argument("--unit-dir", metavar="DIR", help="also write the unit here (e.g. /etc/systemd/system)")
    p.add_argument("--user", help="the user the service runs as (default: root)")
    p.add_argument("--keep", type=int, default=3, help="releases kept for a rollback, the new one included (default 3)")


def run(args):
    if args.keep < 1:
        raise DeployError("--keep must be >= 1")
    install(args.bundle, args.prefix, python=args.python, unit_dir=args.unit_dir, user=args.user, keep=args.keep,
            report=lambda line: print(line, flush=True))
    return 0
