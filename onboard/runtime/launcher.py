"""Start the on-board runtime: `python -m onboard` or `legged-mcl run`.

Reads the robot TOML ([filter], [runtime], [behaviour]), opens the HAL
backend its URL names, and runs the fixed-rate loop until Ctrl-C / SIGTERM,
the end of a replayed log, or --cycles / --seconds. With --record, every HAL
input goes to a log together with the seed, config and calibration, so
`--hal replay://LOG` reproduces the run's estimates exactly (the replay takes
seed, config and calibration from the log unless they are given).

A backend whose header names a map (`sim://?map=corridor`, or a log
of one), or `--map YAML`, makes it a laser robot: the localizer is the scan
localizer ([scan] table), the loop runs at the scan rate, and the tasks are
scan and patrol.
"""

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from hal.combined import CombinedBackend
from hal.registry import open_backend
from onboard.errors import ConfigError, LeggedMclError
from onboard.landmarks.distance_correction import DistanceCorrection, load_calibration
from onboard.landmarks.field import load_field
from onboard.logs.log_format import LOG_VERSION, wall_clock_now
from onboard.resources import portable
from onboard.safe_files import read_regular
from onboard.runtime.config import TASKS, RobotConfig, load_robot_config
from onboard.runtime.odometry_calibration import load_odometry_calibration
from onboard.runtime.recorder import Recorder
from onboard.runtime.recordings import RecordingsBudget
from onboard.runtime.service import ServiceNotifier
from onboard.runtime.settings import (RunSettings, build_driver, settings_from_header, settings_header,
                                      distances_of_header, with_overrides, without_uncorrected_distances,
                                      world_of_header)
from onboard.vision.colour_table import MAX_TABLE_BYTES
from onboard.vision.detector import SIM_COLOUR_TABLE

MAP_TASKS = ("scan", "patrol")  # what a robot localizing in a map (no field) can do


def add_arguments(p):
    p.add_argument("--config", metavar="ROBOT.toml", help="robot config: [filter], [runtime], [behaviour] tables")
    p.add_argument("--hal", metavar="URL", help="backend: sim://?seed=N, replay://LOG, serial:///dev/ttyUSB0?baud=... "
                                                "(default: [runtime].hal)")
    p.add_argument("--camera", metavar="URL", help="a separate camera backend, e.g. v4l2:///dev/video0 or "
                                                   "zmq://host:5557 (default: [runtime].camera, else the --hal backend's own)")
    p.add_argument("--scanner", metavar="URL", help="a separate range scanner, e.g. sicks300:///dev/ttyUSB1?baud=500000 "
                                                     "(default: [runtime].scanner)")
    p.add_argument("--map", metavar="YAML", help="localize by laser in this map_server map instead of on the field "
                                                 "(default: the backend's map, e.g. sim://?map=...)")
    p.add_argument("--telemetry", metavar="ENDPOINT", help="ZMQ bind address (default [runtime].telemetry, tcp://127.0.0.1:5556: "
                                                            "this machine only; tcp://*:5556 for every interface); 'none' disables")
    p.add_argument("--record", metavar="LOG", help="record every HAL input (and seed, config) to LOG")
    p.add_argument("--force", action="store_true", help="let --record replace an existing file")
    p.add_argument("--seed", type=int, help="filter seed (default 0; a replay uses the recorded one)")
    p.add_argument("--initial-pose", metavar="X,Y,THETA[,SXY,STHETA]",
                   help="start from a Gaussian cloud there (m, rad; spread default 0.2 m, 0.1 rad) instead of anywhere")
    p.add_argument("--task", choices=TASKS, help="what the robot does (default: [runtime].task)")
    p.add_argument("--calibration", metavar="CAL", help="distance-correction TOML (default: [runtime].calibration)")
    p.add_argument("--cycles", type=int, help="stop after this many cycles")
    p.add_argument("--seconds", type=float, help="stop after this many seconds of loop time")
    p.add_argument("--quiet", action="store_true", help="no status line every second")
    p.add_argument("--fast", action="store_true", help="do not wait for deadlines: run sim or replay as fast as "
                                                        "the CPU allows (timing and overruns as at the real rate)")
    p.add_argument("--stats-json", metavar="PATH", help="write the final stats (timing, counters, memory) as JSON")


@dataclass(frozen=True)
class Launch:
    """What to start: the robot config, the backends by URL, the outputs, and what
    overrides a replayed log's recorded settings. None takes the robot config's
    [runtime] value (for a replay: the recorded one)."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    robot_given: bool = False  # a replay runs with `robot` instead of its recorded config
    hal: str | None = None
    camera: str | None = None
    scanner: str | None = None
    map: str | None = None
    telemetry: str | None = None  # "" or "none": no telemetry
    record: str | None = None
    force: bool = False  # --record may replace an existing file
    seed: int | None = None
    task: str | None = None
    calibration: DistanceCorrection | str | None = None  # a calibration, or its TOML path
    fast: bool = False  # a virtual clock: as fast as the CPU allows
    initial_pose: str | None = None  # "x,y,theta[,sigma_xy,sigma_theta]" (settings.parse_initial_pose)


def launch_from_args(args) -> Launch:
    """The Launch the command line asks for."""
    return Launch(robot=load_robot_config(args.config), robot_given=args.config is not None, hal=args.hal,
                  camera=args.camera, scanner=args.scanner, map=args.map, telemetry=args.telemetry,
                  record=args.record, force=args.force, seed=args.seed, task=args.task, calibration=args.calibration,
                  fast=args.fast, initial_pose=args.initial_pose)


def parse_launch(argv) -> Launch:
    """The Launch of `legged-mcl run ARGV`: tools and tests start the runtime as the command line would."""
    import argparse

    p = argparse.ArgumentParser(prog="legged-mcl run")
    add_arguments(p)
    return launch_from_args(p.parse_args(argv))


def build(launch: Launch, backend=None):
    """The Runtime with its backend, driver, telemetry, recorder and control channel
    opened, and the one-line warnings to print: (runtime, warnings). `backend`, when
    given, is used instead of opening `hal` (a tool's wrapped backend). Whatever
    fails, everything opened is closed again and no log is left behind."""
    fix_mmap_threshold()  # for every process that runs the loop: `python -m onboard`, the soak, tests
    robot = launch.robot
    rt = _runtime_config(robot.runtime, launch)
    field = load_field(rt.field)
    opened = []
    try:
        backend = open_sources(rt, field, opened, backend, scanner=robot.scanner)
        settings, rt = _settings(launch, robot, rt, backend, field)
        runtime, warnings = _runtime(launch, settings, rt, backend, opened)
        runtime.trim_heap = heap_trimmer()
    except BaseException:
        for thing in reversed(opened):
            if thing is not None:
                thing.close()
        raise
    return runtime, warnings


def open_sources(rt, field, opened, backend=None, scanner=None):
    """The HAL backend [runtime] hal names (or `backend`), combined with the camera and
    the scanner [runtime] names; appends what it opens to `opened` (the caller closes them).
    `scanner`: the robot's [scanner] (what a simulated backend simulates)."""
    if backend is None:
        backend = open_backend(rt.hal, field=field, scanner=scanner)
    opened.append(backend)
    for extra in (rt.camera, rt.scanner):
        if extra:
            backend = CombinedBackend(backend, open_backend(extra, field=field, scanner=scanner))
            opened.append(backend)
    return backend


def _runtime_config(rt, launch):
    changes = {k: v for k, v in (("hal", launch.hal), ("task", launch.task), ("telemetry", launch.telemetry),
                                 ("camera", launch.camera), ("scanner", launch.scanner)) if v is not None}
    if isinstance(launch.calibration, str):
        changes["calibration"] = launch.calibration
    if changes.get("telemetry") == "none":
        changes["telemetry"] = ""
    return dataclasses.replace(rt, **changes)


def _settings(launch, robot, rt, backend, field):
    """The run's settings: a replayed log's as recorded (what the launch gives
    instead applied over them), a live source's from the robot config."""
    header = backend.header
    if launch.task is None and header.get("scenario") in TASKS:  # sim://?scenario=... says what to do
        rt = dataclasses.replace(rt, task=header["scenario"])
    calibration = launch.calibration if isinstance(launch.calibration, DistanceCorrection) else None
    if backend.replays_a_log:
        s = settings_from_header(header, where=f"{rt.hal}: header")
        if calibration is None and rt.calibration:
            calibration = load_calibration(rt.calibration)
        odometry = odometry_calibration(rt) if rt.calibration or rt.odometry_calibration else None
        s = with_overrides(s, robot=robot if launch.robot_given else None, calibration=calibration, seed=launch.seed,
                           map=launch.map, odometry=odometry, initial_pose=launch.initial_pose)
        if "robot" not in header or launch.robot_given:  # a robot's recording runs as it ran
            s = without_uncorrected_distances(s)
        if launch.robot_given:
            s = dataclasses.replace(s, robot=dataclasses.replace(s.robot, runtime=rt))
        else:  # the recorded loop, with this launch's outputs and task
            rt = dataclasses.replace(s.robot.runtime, hal=rt.hal, telemetry=rt.telemetry, task=rt.task)
            if not (isinstance(header.get("robot"), dict) and "runtime" in header["robot"]):
                rt = dataclasses.replace(rt, rate=_log_rate(header, rt.rate))  # a simulated or imported log's own
            s = dataclasses.replace(s, robot=dataclasses.replace(s.robot, runtime=rt))
        return s, rt
    world = {"map": launch.map, "map_sha256": None} if launch.map else world_of_header(header, default_field=field)
    if world.get("map"):  # recorded so that a replay from elsewhere finds it, and knows if it changed
        from onboard.laser.occupancy_map import map_digest  # a laser robot's (no laser imports for the others)

        world.update(map=portable("maps", world["map"]), map_sha256=map_digest(world["map"]))
        rt = dataclasses.replace(rt, rate=_log_rate(header, rt.rate))  # the sim's scan rate
    if calibration is None:
        calibration = load_calibration(rt.calibration or None)
    table = Path(rt.colour_table) if rt.colour_table else SIM_COLOUR_TABLE
    try:
        colour_table = read_regular(table, MAX_TABLE_BYTES)
    except OSError as e:
        raise ConfigError(f"{table}: cannot read the colour table: {e.strerror}") from None
    robot = dataclasses.replace(robot, runtime=rt)
    s = RunSettings(robot=robot, seed=launch.seed or 0, calibration=calibration, colour_table=colour_table,
                    odometry=odometry_calibration(rt), distances=distances_of_header(header), **world)
    return without_uncorrected_distances(with_overrides(s, initial_pose=launch.initial_pose)), rt


def _log_rate(header, default):
    """The record rate a source's header states (`rate`, records per second: a simulator's or
    an imported log's scan rate), else `default`."""
    rate = header.get("rate")
    if isinstance(rate, (int, float)) and not isinstance(rate, bool) and 0 < rate <= 1000:
        return float(rate)
    return default


def odometry_calibration(rt):
    """[runtime] odometry_calibration's [odometry] table, else the calibration file's when it has one."""
    if rt.odometry_calibration:
        return load_odometry_calibration(rt.odometry_calibration)
    return load_odometry_calibration(rt.calibration, required=False)


def _runtime(launch, s, rt, backend, opened):
    """The Runtime for settings `s`; appends what it opens to `opened`."""
    from onboard.runtime.loop import Outputs, Runtime, apply_scheduling
    from onboard.runtime.machine import fingerprint

    warnings = []
    if s.kind == "laser":
        if rt.task not in MAP_TASKS:
            raise LeggedMclError(f"task '{rt.task}' needs a field; in a map the tasks are {', '.join(MAP_TASKS)}")
    warnings += list(s.notes)  # what the settings chose for the user (also in the log's header)
    driver = build_driver(s)
    if driver.camera is not None:
        warnings += driver.camera.warnings()  # a colour table that cannot see some landmarks
    if s.kind == "laser" and s.initial_pose is None and not len(driver.loc.grid.markers):
        from onboard.laser.symmetry import symmetry_warning

        warnings += [w for w in (symmetry_warning(driver.loc.grid, s.map),) if w]  # markers would break it
    settings = settings_header(s)
    static = static_settings(settings)
    rec_header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": backend.header.get("source", "robot"),
                  "hal": rt.hal, "machine": fingerprint(), "wall_clock": _wall_clock(backend), **settings,
                  **{k: v for k, v in backend.header.items() if k in COPIED_HEADER_KEYS}}
    outputs = Outputs(static=static, record_header=rec_header)
    outputs.telemetry = _open_telemetry(rt)
    opened.append(outputs.telemetry)
    if rt.control:
        from onboard.runtime.control import ControlServer

        outputs.control = ControlServer(rt.control, rt.control_secret_key, rt.control_clients)
        opened.append(outputs.control)
    service = ServiceNotifier()
    if service.active:  # started by systemd (Type=notify): READY, WATCHDOG, STOPPING
        outputs.service = service
        opened.append(service)
    runtime = Runtime(backend, driver, rt, s.robot.behaviour, outputs, **_clock(launch.fast))
    record = launch.record
    if record is None and rt.record_runs and not backend.replays_a_log:  # a service's black box
        record = run_recording_path(rt.recordings)
    if rt.record_runs or rt.control:  # recordings go under [runtime] recordings: keep its disk budget
        outputs.budget = RecordingsBudget(rt.recordings, rt.recordings_budget_mb, current=runtime.recordings_in_progress)
        opened.append(outputs.budget)
    if record:  # last: nothing after it can fail and leave an empty log
        outputs.recorder = _open_recorder(record, rec_header, rt, launch.force)
    return runtime, apply_scheduling(rt) + warnings


def run_recording_path(directory, now=None):
    """recordings/run-<UTC time>.log, a name no file has yet."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(now))
    path = os.path.join(directory, f"run-{stamp}.log")
    n = 1
    while os.path.lexists(path):
        n += 1
        path = os.path.join(directory, f"run-{stamp}-{n}.log")
    return path


def _wall_clock(backend):
    """The wall clock at loop time 0: now (the run starts), or, replaying a log, the one
    its header records (the records keep that run's times)."""
    recorded = backend.header.get("wall_clock")
    if backend.replays_a_log and isinstance(recorded, dict):
        return recorded
    return wall_clock_now()


COPIED_HEADER_KEYS = ("seed", "rate", "disturbance", "scanner_max_range", "scenario", "camera")  # the source's own


KEY_SETTINGS = ("control_secret_key", "control_clients", "telemetry_secret_key", "telemetry_clients")


def static_settings(settings):
    """The run's settings as `static` telemetry publishes them: numbers and names, not
    files (no colour table), and never where the keys are (only whether they are set)."""
    out = {k: v for k, v in settings.items() if k != "colour_table"}
    robot = out.get("robot")
    if isinstance(robot, dict) and isinstance(robot.get("runtime"), dict):
        runtime = {k: (bool(v) if k in KEY_SETTINGS else v) for k, v in robot["runtime"].items()}
        out["robot"] = dict(robot, runtime=runtime)
    return out


def _open_telemetry(rt):
    if not rt.telemetry:
        return None
    from onboard.runtime.keys import load_client_keys, load_server_keys
    from onboard.runtime.telemetry import Telemetry

    curve = None
    if rt.telemetry_secret_key:
        curve = (*load_server_keys(rt.telemetry_secret_key), load_client_keys(rt.telemetry_clients))
    return Telemetry(rt.telemetry, max_subscribers=rt.telemetry_max_subscribers, curve=curve,
                     framing=rt.telemetry_framing)


def _open_recorder(path, rec_header, rt, force):
    try:
        return Recorder(path, rec_header, max_queue=rt.record_queue, exclusive=not force)
    except FileExistsError:
        raise LeggedMclError(f"{path}: exists; give --force to record over it") from None
    except OSError as e:
        raise LeggedMclError(f"{path}: cannot record: {e.strerror}") from None


def _clock(fast):
    """A virtual clock for --fast; the real one otherwise."""
    if not fast:
        return {}
    from onboard.runtime.fixed_rate import VirtualClock

    virtual = VirtualClock()
    return {"clock": virtual, "sleep": virtual.sleep}


MMAP_THRESHOLD = 64 * 1024  # bytes: blocks this big get memory of their own, returned when freed


def fix_mmap_threshold(size=MMAP_THRESHOLD):
    """Keep glibc's mmap threshold fixed. glibc raises it each time a block above it is
    freed; after the first camera frames (100 kB each) every frame then comes from the
    heap, which creeps (a replay of frames with recording on grew 1.3 MB a minute to 53 MB
    in 2.5 min; fixed, it ends at 44 MB). M_MMAP_THRESHOLD is mallopt's -3; nothing where
    the C library has no mallopt."""
    try:
        import ctypes

        ctypes.CDLL(None).mallopt(-3, size)
    except (OSError, AttributeError, TypeError):
        pass


def heap_trimmer():
    """glibc's malloc_trim(0) as a function of no arguments, or None where the C library
    has none. It gives the system back the heap pages that freed memory left whole: what
    a fault took and let go (a connection flood's per-connection buffers, a subscription
    flood's queue) otherwise stays resident (docs/performance.md: the figures with and
    without it under the soak's faults, and what a trim costs)."""
    try:
        import ctypes

        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    trim.argtypes = [ctypes.c_size_t]
    return lambda: trim(0)


def run(args):
    if args.cycles is not None and args.cycles < 1 or args.seconds is not None and args.seconds <= 0:
        raise LeggedMclError("--cycles must be >= 1 and --seconds > 0")
    runtime, warnings = build(launch_from_args(args))
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    previous_handlers = runtime.install_signal_handlers()
    cycles = args.cycles
    if args.seconds is not None:
        n = int(round(args.seconds * runtime.cfg.rate))
        cycles = n if cycles is None else min(cycles, n)
    report = None if args.quiet else (lambda st: print(summary_line(st, runtime), file=sys.stderr, flush=True))
    try:
        runtime.run(cycles, report=report, report_every=max(1, int(round(runtime.cfg.rate))))
    finally:
        runtime.close()  # never raises for a disk's sake: the stats below are written whatever happened
        runtime.restore_signal_handlers(previous_handlers)
    stats = runtime.stats()
    if runtime.backend.warning:
        print(f"warning: {runtime.backend.warning}", file=sys.stderr)
    if runtime.recorder is not None and runtime.recorder.error:
        print(f"warning: {runtime.recorder.error}", file=sys.stderr)
    print(summary_line(stats, runtime, stopped=True))
    if args.stats_json:
        try:
            with open(args.stats_json, "w") as f:
                json.dump(stats, f, indent=1, sort_keys=True)
        except OSError as e:
            raise LeggedMclError(f"{args.stats_json}: cannot write: {e.strerror}") from None
    return 0


def summary_line(stats, runtime, stopped=False):
    """The console's line about the run; `stopped`: the last one, after the run ended and closed its devices."""
    e = runtime.estimate
    line = (f"{'stopped after ' if stopped else ''}cycle {stats['cycles']}: pose {e.x:+.3f} {e.y:+.3f} m {e.theta:+.3f} rad (conf {e.confidence:.2f}); "
            f"cycle {stats.get('total_ms_median', 0):.2f} ms median, {stats.get('total_ms_p99', 0):.2f} p99; "
            f"overruns {stats.get('overruns', 0)}; bad records {stats['bad_records']}")
    if stats.get("sim_ms_median", 0) > 0:  # the simulator's work is not the robot's: said apart
        line += (f" (the simulator took {stats['sim_ms_median']:.2f} ms median a cycle besides, not in the cycle"
                 + ("; overruns are the simulator's" if stats.get("overruns") else "") + ")")
    if runtime.truth is not None:
        tx, ty, _ = runtime.truth
        line += f"; error {100 * math.hypot(e.x - tx, e.y - ty):.1f} cm"
    if runtime.recorder is not None:
        r = runtime.recorder
        line += f"; recorded {max(r.written - 1, 0)} ({max(r.on_disk - 1, 0)} on disk, dropped {r.dropped})"
    if "serial_link_alive" in stats:
        state = "closed (stopped; " if stopped else ("up (" if stats["serial_link_alive"] else "DOWN (")
        line += (f"; serial link {state}outages {stats['serial_outages']}, "
                 f"{stats['serial_outage_seconds']:.1f} s down, bad frames {stats['serial_bad_crc'] + stats['serial_bad_cobs']})")
    return line


def main(argv=None):
    import argparse

    p = argparse.ArgumentParser(prog="python -m onboard", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except LeggedMclError as e:
        print(f"onboard: error: {e}", file=sys.stderr)
        return 2
