"""`legged-mcl deploy check`: is this robot ready to run its installed release?

Run on the target, with only the on-board libraries. Each check prints one
line, `PASS`, `WARN` or `FAIL`, as it finishes; the exit code is 1 when any
failed. In order: Python, the four libraries, BLAS threads, the manifest's
hashes, the robot's files, the clock, the disk for recordings, the serial
device, the HAL delivering records and the camera a frame, the service unit,
and a self-benchmark of the whole cycle with vision on this CPU
(onboard.deploy.benchmark) against the frame period.

The release checked is `--prefix DIR`'s current one, or the one whose venv runs
this command. Stop the service first (`systemctl stop legged-mcl`): the check
opens the same devices.
"""

import importlib
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from onboard.deploy.manifest import bundle_path, read_manifest, verify_files
from onboard.errors import DeployError, LeggedMclError

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
LIBRARIES = {"numpy": "numpy", "pyserial": "serial", "pyzmq": "zmq", "msgpack": "msgpack"}  # distribution: module
BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
RELEASE_FOLDERS = ("robot", "bench")  # what an installed release keeps of its bundle (the wheels are in its venv)
MIN_FREE_MB = 100.0  # below this a robot cannot record at all


@dataclass(frozen=True)
class Finding:
    level: str  # PASS, WARN or FAIL
    name: str
    detail: str

    def line(self) -> str:
        return f"{self.level}  {self.name}: {self.detail}"


def find_release(prefix=None):
    """(the installed release to check, its installation prefix): `prefix`'s `current`, else
    the release this Python's venv belongs to (<prefix>/releases/<id>/venv)."""
    if prefix is not None:
        release = Path(prefix) / "current"
        if not (release / "manifest.json").exists():
            raise DeployError(f"{prefix}: no installed release (no current/manifest.json; run `deploy install` first)")
        return release, Path(prefix)
    here = Path(sys.prefix).parent
    if (here / "manifest.json").exists():
        return here, here.parent.parent if here.parent.name == "releases" else None
    raise DeployError("not run from an installed release: give --prefix DIR (the one `deploy install` used)")


class Check:
    """The checks, in order; `report(finding)` is called as each one finishes."""

    def __init__(self, release, prefix=None, report=print, hal=None, listen=3.0, bench=True):
        self.release, self.prefix = Path(release), (Path(prefix) if prefix is not None else None)
        self.report, self.hal_url, self.listen, self.bench = report, hal, listen, bench
        self.findings = []
        self.manifest = None
        self.robot = self.field = None

    def add(self, level, name, detail):
        f = Finding(level, name, detail)
        self.findings.append(f)
        self.report(f.line())

    def run(self) -> int:
        for step in (self.python, self.libraries, self.blas, self.hashes, self.robot_files, self.clock, self.disk,
                     self.serial_device, self.hal, self.unit, self.self_benchmark):
            try:
                step()
            except LeggedMclError as e:
                self.add(FAIL, step.__name__.replace("_", " "), str(e))
            except Exception as e:  # a check must report, never crash
                self.add(FAIL, step.__name__.replace("_", " "), f"{type(e).__name__}: {e}")
        failed = sum(f.level == FAIL for f in self.findings)
        warned = sum(f.level == WARN for f in self.findings)
        self.report(f"{'FAIL' if failed else 'PASS'}  summary: {len(self.findings)} checks, {failed} failed, "
                    f"{warned} warnings")
        return 1 if failed else 0

    # -- the checks ---------------------------------------------------------------
    def python(self):
        self.manifest = read_manifest(self.release)
        want = str(self.manifest.get("target", {}).get("python", ""))
        have = f"{sys.version_info.major}.{sys.version_info.minor}"
        detail = f"{sys.version.split()[0]} at {sys.executable}"
        if sys.version_info < (3, 11):
            self.add(FAIL, "python", detail + "; legged-mcl needs 3.11 or newer")
        elif want and want != have:
            self.add(FAIL, "python", detail + f"; the bundle's wheels are for Python {want}")
        else:
            self.add(PASS, "python", detail)

    def libraries(self):
        bundled = self.manifest.get("requirements", {})
        for dist, module in LIBRARIES.items():
            try:
                mod = importlib.import_module(module)
            except Exception as e:
                self.add(FAIL, dist, f"does not import: {type(e).__name__}: {e}")
                continue
            version = str(getattr(mod, "__version__", None) or getattr(mod, "VERSION", "?"))
            if dist == "msgpack" and isinstance(getattr(mod, "version", None), tuple):
                version = ".".join(map(str, mod.version))
            want = bundled.get(dist)
            if want and want != version:
                self.add(WARN, dist, f"{version} imports, but the bundle carries {want} (installed from elsewhere?)")
            else:
                self.add(PASS, dist, f"{version} from {Path(mod.__file__).parent}")

    def blas(self):
        values = {v: os.environ.get(v) for v in BLAS_VARIABLES}
        wrong = {k: v for k, v in values.items() if v != "1"}
        if wrong:
            self.add(FAIL, "BLAS threads", ", ".join(f"{k}={v}" for k, v in wrong.items()) +
                     ": the loop's numpy would start extra threads that take the walk's CPU; set them to 1")
        else:
            self.add(PASS, "BLAS threads", "pinned to 1 (" + ", ".join(f"{k}=1" for k in values) + ")")

    def hashes(self):
        problems = verify_files(self.release, self.manifest, under=RELEASE_FOLDERS)
        listed = [k for k in self.manifest["files"] if k.split("/")[0] in RELEASE_FOLDERS]
        if problems:
            self.add(FAIL, "manifest", f"{len(problems)} of {len(listed)} files differ: {problems[0]}")
        else:
            code = self.manifest.get("code", {})
            self.add(PASS, "manifest", f"{len(listed)} files match their SHA-256 (legged-mcl "
                                       f"{self.manifest.get('package', {}).get('version', '?')}, "
                                       f"{code.get('describe', 'unknown code version')})")

    def robot_files(self):
        from onboard.deploy.robot_files import load_robot_files

        self.robot, self.field, loaded = load_robot_files(self.release, self.manifest)
        self.add(PASS, "robot files", "; ".join(loaded))

    def clock(self):
        info = time.get_clock_info("monotonic")
        samples = [time.monotonic() for _ in range(20000)]
        backwards = sum(b < a for a, b in zip(samples, samples[1:]))
        t0, p0 = time.monotonic(), time.perf_counter()
        time.sleep(0.2)
        ratio = (time.monotonic() - t0) / max(time.perf_counter() - p0, 1e-9)
        detail = f"{info.implementation}, resolution {info.resolution * 1e9:.0f} ns"
        if not info.monotonic or backwards:
            self.add(FAIL, "clock", detail + f"; went backwards {backwards} times in 20000 reads")
        elif info.resolution > 1e-3 or abs(ratio - 1) > 0.01:
            self.add(WARN, "clock", detail + f"; too coarse or drifting against perf_counter ({ratio:.4f})")
        else:
            self.add(PASS, "clock", detail + ", never went backwards in 20000 reads")

    def disk(self):
        rt = self.robot.runtime
        folder = Path(rt.recordings)
        if not folder.is_absolute():
            folder = (self.prefix or Path.cwd()) / folder
        if not folder.is_dir():
            self.add(FAIL if rt.record_runs else WARN, "recordings", f"{folder}: no such directory")
            return
        try:
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".check-"):
                pass
        except OSError as e:
            self.add(FAIL, "recordings", f"{folder}: not writable: {e.strerror}")
            return
        st = os.statvfs(folder)
        free = st.f_bavail * st.f_frsize / 2**20
        budget = rt.recordings_budget_mb
        detail = f"{folder}: {free:.0f} MB free, budget {budget:.0f} MB" if budget else f"{folder}: {free:.0f} MB free, no budget"
        if free < MIN_FREE_MB:
            self.add(FAIL, "recordings", detail + f"; under {MIN_FREE_MB:.0f} MB nothing can be recorded")
        elif budget and free < budget:
            self.add(WARN, "recordings", detail + "; the disk fills before the budget is reached (a full disk "
                                                 "suspends recording, localization goes on)")
        else:
            self.add(PASS, "recordings", detail)

    def _hal(self):
        return self.hal_url or self.robot.runtime.hal

    def serial_device(self):
        from urllib.parse import urlsplit

        url = self._hal()
        parts = urlsplit(url)
        if parts.scheme != "serial":
            self.add(WARN if parts.scheme == "sim" else PASS, "serial device",
                     f"the HAL is {url}" + (": a simulator, no device on this robot is used" if parts.scheme == "sim"
                                            else ": no serial device"))
            return
        device = parts.netloc + parts.path
        try:
            st = os.stat(device)
        except FileNotFoundError:
            self.add(FAIL, "serial device", f"{device}: no such device (is the controller plugged in? `ls /dev/serial/by-id`)")
            return
        if not stat.S_ISCHR(st.st_mode):
            self.add(FAIL, "serial device", f"{device}: not a character device")
            return
        if not os.access(device, os.R_OK | os.W_OK):
            self.add(FAIL, "serial device", f"{device}: not readable and writable by this user (add it to the "
                                            f"device's group, e.g. dialout)")
            return
        try:
            fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            os.close(fd)
        except OSError as e:
            self.add(FAIL, "serial device", f"{device}: cannot open: {e.strerror}")
            return
        self.add(PASS, "serial device", f"{device}: a character device, opened for reading and writing")

    def hal(self):
        """The HAL opens and delivers records; the camera (or the HAL's own) delivers a frame."""
        import dataclasses

        from onboard.logs import records as R
        from onboard.runtime.launcher import open_sources

        rt = dataclasses.replace(self.robot.runtime, hal=self._hal())
        opened, kinds = [], {}
        try:
            backend = open_sources(rt, self.field, opened, scanner=self.robot.scanner if self.robot else None)
            end = time.monotonic() + self.listen
            while time.monotonic() < end and not backend.finished:
                for rec in backend.poll():
                    kind = rec.get("type") if isinstance(rec, dict) else None
                    kinds[kind] = kinds.get(kind, 0) + 1
                if R.FRAME in kinds and kinds.keys() - set(R.SENSOR_RECORDS):
                    break
                time.sleep(1.0 / rt.rate)
        finally:
            for thing in reversed(opened):
                thing.close()
        got = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items(), key=lambda kv: str(kv[0]))) or "nothing"
        motion = {R.ODOMETRY, R.JOINTS} & kinds.keys()
        self.add(PASS if motion or R.SCAN in kinds else FAIL, "hal",
                 f"{rt.hal} opened; in {self.listen:.0f} s: {got}")
        camera = rt.camera or rt.hal
        if R.FRAME in kinds:
            self.add(PASS, "camera", f"{camera} delivered {kinds[R.FRAME]} frames")
        elif R.LANDMARKS in kinds or R.SCAN in kinds:
            what = "landmark observations" if R.LANDMARKS in kinds else "scans"
            self.add(PASS, "camera", f"{camera} delivered {what} (no camera frames: vision is not run on this robot)")
        else:
            self.add(FAIL, "camera", f"{camera}: no frame, observation or scan in {self.listen:.0f} s")

    def unit(self):
        from onboard.deploy.systemd_unit import UNIT_NAME

        if self.prefix is None:
            self.add(WARN, "service", "not an installed release: no unit to check")
            return
        path = self.prefix / UNIT_NAME
        if not path.exists():
            self.add(WARN, "service", f"{path}: no unit (run `deploy install`)")
            return
        analyze = shutil.which("systemd-analyze")
        if analyze is None:
            self.add(PASS, "service", f"{path} written (systemd-analyze not here to verify it)")
            return
        res = subprocess.run([analyze, "verify", str(path)], capture_output=True, text=True, timeout=60)
        lines = [ln for ln in (res.stderr + res.stdout).splitlines() if ln.strip()]
        if res.returncode != 0:
            self.add(FAIL, "service", f"{path}: systemd-analyze verify: {lines[0] if lines else res.returncode}")
        else:
            self.add(PASS, "service", f"{path}: systemd-analyze verify finds nothing wrong")

    def self_benchmark(self):
        from onboard.deploy.benchmark import self_benchmark, verdict

        if not self.bench:
            self.add(WARN, "self-benchmark", "skipped (--no-bench)")
            return
        log = bundle_path(self.release, self.manifest, "bench", "log")
        if log is None:
            self.add(WARN, "self-benchmark", "the bundle carries no benchmark input")
            return
        map_yaml = bundle_path(self.release, self.manifest, "robot", "map")
        result = self_benchmark(bundle_path(self.release, self.manifest, "robot", "config"), log,
                                str(map_yaml) if map_yaml else None)
        level, detail = verdict(result)
        self.add(level, "self-benchmark", f"{result['cpu']}: {detail}; peak memory {result['peak_memory_mb']:.1f} MB")
        at_bundle = self.manifest.get("budget")
        if isinstance(at_bundle, dict) and at_bundle.get("total_ms_median"):
            self.report(f"      (when bundled, on {at_bundle.get('cpu', '?')}: whole cycle "
                        f"{at_bundle['total_ms_median']:.2f} ms median)")


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="legged-mcl deploy check", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))


def add_arguments(p):
    p.add_argument("--prefix", metavar="DIR", help="the installation to check (default: the one running this command)")
    p.add_argument("--hal", metavar="URL", help="check this HAL backend instead of the robot config's")
    p.add_argument("--listen", type=float, default=3.0, help="seconds to wait for the HAL's records (default 3)")
    p.add_argument("--no-bench", action="store_true", help="skip the self-benchmark")


def run(args) -> int:
    if not args.listen > 0:
        raise DeployError("--listen must be > 0")
    release, prefix = find_release(args.prefix)
    print(f"legged-mcl deploy check: {release.resolve()}", flush=True)
    return Check(release, prefix, report=lambda line: print(line, flush=True), hal=args.hal, listen=args.listen,
                 bench=not args.no_bench).run()
