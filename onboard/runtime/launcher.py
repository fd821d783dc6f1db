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

from hal.registry import open_backend
from onboard import __version__
from onboard.runtime.config import ODOMETRY_SOURCES, TASKS, load_robot_config
from onboard.landmarks.distance_correction import load_calibration
from onboard.errors import LeggedMclError
from onboard.landmarks.field import load_field
from onboard.landmarks.localizer import Localizer
from onboard.runtime.recorded import field_from_header, recorded, recorded_seed
from onboard.logs.log_format import LOG_VERSION

MAP_TASKS = ("scan", "patrol")  # what a robot localizing in a map (no field) can do
HELP = "run the on-board localization loop (HAL backend by URL, telemetry, recording)"


def add_arguments(p):
    p.add_argument("--config", metavar="ROBOT.toml", help="robot config: [filter], [runtime], [behaviour] tables")
    p.add_argument("--hal", metavar="URL", help="backend: sim://?seed=N, replay://LOG, serial:///dev/ttyUSB0?baud=... "
                                                "(default: [runtime].hal)")
    p.add_argument("--camera", metavar="URL", help="a separate camera backend, e.g. v4l2:///dev/video0 or "
                                                   "zmq://host:5557 (default: the --hal backend's own camera)")
    p.add_argument("--scanner", metavar="URL", help="a separate range scanner, e.g. sicks300:///dev/ttyUSB1?baud=500000")
    p.add_argument("--map", metavar="YAML", help="localize by laser in this map_server map instead of on the field "
                                                 "(default: the backend's map, e.g. sim://?map=...)")
    p.add_argument("--telemetry", metavar="ENDPOINT", help="ZMQ PUB endpoint, e.g. tcp://*:5556; 'none' disables")
    p.add_argument("--record", metavar="LOG", help="record every HAL input (and seed, config) to LOG")
    p.add_argument("--seed", type=int, help="filter seed (default 0; a replay uses the recorded one)")
    p.add_argument("--task", choices=TASKS, help="what the robot does (default: [runtime].task)")
    p.add_argument("--calibration", metavar="CAL", help="distance-correction TOML (default: [runtime].calibration)")
    p.add_argument("--cycles", type=int, help="stop after this many cycles")
    p.add_argument("--seconds", type=float, help="stop after this many seconds of loop time")
    p.add_argument("--quiet", action="store_true", help="no status line every second")
    p.add_argument("--fast", action="store_true", help="do not wait for deadlines: run sim or replay as fast as "
                                                        "the CPU allows (timing and overruns as at the real rate)")
    p.add_argument("--stats-json", metavar="PATH", help="write the final stats (timing, counters, memory) as JSON")


def _runtime_config(robot, args):
    rt = robot.runtime
    changes = {k: v for k, v in (("hal", args.hal), ("task", args.task), ("calibration", args.calibration),
                                 ("telemetry", args.telemetry)) if v is not None}
    if changes.get("telemetry") == "none":
        changes["telemetry"] = ""
    return dataclasses.replace(rt, **changes)


def build(args):
    """The Runtime with its backend, telemetry and recorder opened, and the one-line
    warnings to print: (runtime, warnings). On an error the backend is closed again."""
    robot = load_robot_config(args.config)
    rt = _runtime_config(robot, args)
    field = load_field(rt.field)
    backend = open_backend(rt.hal, field=field)
    try:
        for extra in (getattr(args, "camera", None), getattr(args, "scanner", None)):
            if extra:
                from hal.combined import CombinedBackend

                backend = CombinedBackend(backend, open_backend(extra, field=field))
        map_path = getattr(args, "map", None) or backend.header.get("map")
        if map_path:
            return _build_scan(args, robot, rt, backend, map_path)
        return _build_field(args, robot, rt, backend, field)
    except LeggedMclError:
        backend.close()
        raise


def _record_header(rt, header, seed, world, copied, **settings):
    """The header of a runtime recording: what a replay needs to run the same filter
    (`world`: the field or the map; `settings`), plus the `copied` keys of the backend's header."""
    return {"type": "header", "t": 0.0, "version": LOG_VERSION, **world, "source": header.get("source", "robot"),
            "hal": rt.hal, "localizer_seed": seed, **settings, **{k: v for k, v in header.items() if k in copied}}


def _build_field(args, robot, rt, backend, field):
    """The Runtime of a legged robot localizing on the field (onboard.landmarks.localizer)."""
    from onboard.runtime.loop import Runtime, apply_scheduling
    from onboard.vision.detector import default_vision

    header = backend.header
    if args.task is None and header.get("scenario") in TASKS:  # sim://?scenario=... says what to do
        rt = dataclasses.replace(rt, task=header["scenario"])
    cfg, cal, seed, legs = robot.filter, load_calibration(rt.calibration or None), args.seed, robot.legs
    if rt.hal.startswith("replay:"):  # the recorded run's field, and its settings unless given here
        field = field_from_header(header, where=f"{rt.hal}: header")
        if args.config is None:
            cfg = recorded(header, "config") or cfg
        if args.calibration is None and not rt.calibration:
            cal = recorded(header, "calibration") or cal
        if seed is None:
            seed = recorded_seed(header)
        if args.config is None and header.get("odometry") in ODOMETRY_SOURCES:  # as the recorded run did
            rt = dataclasses.replace(rt, odometry=header["odometry"])
            legs = recorded(header, "legs") or legs
    seed = seed or 0
    localizer = Localizer(field, cfg, cal, seed=seed)
    calibration = None if cal.is_identity else dataclasses.asdict(cal)
    static = {"field": field.to_dict(), "config": dataclasses.asdict(cfg), "runtime": dataclasses.asdict(rt),
              "calibration": calibration, "seed": seed, "version": __version__}
    rec_header = _record_header(rt, header, seed, {"field": field.to_dict()}, ("seed", "rate", "disturbance"),
                                config=dataclasses.asdict(cfg), calibration=calibration, odometry=rt.odometry,
                                legs=dataclasses.asdict(legs))
    telemetry, recorder, control = _open_outputs(args, rt, rec_header)
    vision = default_vision(field, rt.colour_table or None, robot.camera)  # used when the camera gives frames
    runtime = Runtime(backend, localizer, rt, robot.behaviour, telemetry, recorder, static=static, legs=legs,
                      vision=vision, control=control, record_header=rec_header, safety=_safety(robot), **_clock(args))
    warnings = apply_scheduling(rt)
    if cfg.distance_updates and cfg.distance_correction and cal.is_identity:
        warnings.append("no distance calibration: distances are used uncorrected, which the paper found worse "
                        "than bearings alone; fit one with `legged-mcl calib` and set [runtime] calibration")
    return runtime, warnings


def _build_scan(args, robot, rt, backend, map_path):
    """The Runtime of a laser robot localizing in a map (onboard.laser.scan_localizer)."""
    from onboard.laser.occupancy_map import load_map
    from onboard.runtime.loop import Runtime, apply_scheduling
    from onboard.laser.scan_localizer import ScanLocalizer

    header = backend.header
    cfg, seed = robot.scan, args.seed
    if rt.hal.startswith("replay:"):  # the recorded run's settings unless given here
        if args.config is None:
            cfg = recorded(header, "scan_config") or cfg
        if seed is None:
            seed = recorded_seed(header)
    seed = seed or 0
    if rt.task not in MAP_TASKS:
        raise LeggedMclError(f"task '{rt.task}' needs a field; in a map the tasks are {', '.join(MAP_TASKS)}")
    if isinstance(header.get("rate"), (int, float)) and header["rate"] > 0:  # the scan rate of the sim or log
        rt = dataclasses.replace(rt, rate=float(header["rate"]))
    localizer = ScanLocalizer(load_map(map_path), cfg, seed=seed)
    map_path = os.path.abspath(map_path)  # recorded so that a replay from elsewhere finds it
    static = {"map": str(map_path), "scan_config": dataclasses.asdict(cfg), "runtime": dataclasses.asdict(rt),
              "seed": seed, "version": __version__}
    rec_header = _record_header(rt, header, seed, {"map": str(map_path)}, ("seed", "rate", "scanner_max_range"),
                                scan_config=dataclasses.asdict(cfg))
    telemetry, recorder, control = _open_outputs(args, rt, rec_header)
    runtime = Runtime(backend, localizer, rt, robot.behaviour, telemetry, recorder, static=static, control=control,
                      record_header=rec_header, safety=_safety(robot), **_clock(args))
    return runtime, apply_scheduling(rt)


def _safety(robot):
    from onboard.runtime.safety import SafetyMonitor

    return SafetyMonitor(robot.safety) if robot.safety.enabled else None


def _open_outputs(args, rt, rec_header):
    """Telemetry, the recorder (with --record) and the control channel (when
    configured), as the runtime config says; closes what it opened when one of
    them fails."""
    telemetry = recorder = control = None
    try:
        telemetry = _open_telemetry(rt)
        if args.record:
            recorder = _open_recorder(args.record, rec_header, rt)
        if rt.control:
            from onboard.runtime.control import ControlServer

            control = ControlServer(rt.control, rt.control_secret_key, rt.control_clients)
    except LeggedMclError:
        for opened in (telemetry, recorder, control):
            if opened is not None:
                opened.close()
        raise
    return telemetry, recorder, control


def _open_telemetry(rt):
    if not rt.telemetry:
        return None
    from onboard.runtime.telemetry import Telemetry

    return Telemetry(rt.telemetry)


def _open_recorder(path, rec_header, rt):
    from onboard.runtime.recorder import Recorder

    try:
        return Recorder(path, rec_header, max_queue=rt.record_queue)
    except OSError as e:
        raise LeggedMclError(f"{path}: cannot record: {e.strerror}") from None


def _clock(args):
    """A virtual clock for --fast; the real one otherwise."""
    if not getattr(args, "fast", False):
        return {}
    from onboard.runtime.fixed_rate import VirtualClock

    virtual = VirtualClock()
    return {"clock": virtual, "sleep": virtual.sleep}


def run(args):
    if args.cycles is not None and args.cycles < 1 or args.seconds is not None and args.seconds <= 0:
        raise LeggedMclError("--cycles must be >= 1 and --seconds > 0")
    runtime, warnings = build(args)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    runtime.install_signal_handlers()
    cycles = args.cycles
    if args.seconds is not None:
        n = int(round(args.seconds * runtime.cfg.rate))
        cycles = n if cycles is None else min(cycles, n)
    report = None if args.quiet else (lambda st: print(summary_line(st, runtime), file=sys.stderr, flush=True))
    try:
        stats = runtime.run(cycles, report=report, report_every=max(1, int(round(runtime.cfg.rate))))
    finally:
        runtime.backend.close()
        if runtime.recorder is not None:
            runtime.recorder.close(t=runtime.sensor_t)
        if runtime.telemetry is not None:
            runtime.telemetry.close()
        if runtime.control is not None:
            runtime.control.close()
    if runtime.backend.warning:
        print(f"warning: {runtime.backend.warning}", file=sys.stderr)
    if runtime.recorder is not None and runtime.recorder.error:
        print(f"warning: {runtime.recorder.error}", file=sys.stderr)
    if args.stats_json:
        try:
            with open(args.stats_json, "w") as f:
                json.dump(runtime.stats(), f, indent=1, sort_keys=True)
        except OSError as e:
            raise LeggedMclError(f"{args.stats_json}: cannot write: {e.strerror}") from None
    print(summary_line(stats, runtime))
    return 0


def summary_line(stats, runtime):
    e = runtime.estimate
    line = (f"cycle {stats['cycles']}: pose {e.x:+.3f} {e.y:+.3f} m {e.theta:+.3f} rad (conf {e.confidence:.2f}); "
            f"cycle {stats.get('total_ms_median', 0):.2f} ms median, {stats.get('total_ms_p99', 0):.2f} p99; "
            f"overruns {stats.get('overruns', 0)}; bad records {stats['bad_records']}")
    if runtime.truth is not None:
        tx, ty, _ = runtime.truth
        line += f"; error {100 * math.hypot(e.x - tx, e.y - ty):.1f} cm"
    if runtime.recorder is not None:
        line += f"; recorded {runtime.recorder.written} (dropped {runtime.recorder.dropped})"
    if "serial_link_alive" in stats:
        state = "up" if stats["serial_link_alive"] else "DOWN"
        line += (f"; serial link {state} (outages {stats['serial_outages']}, "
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
