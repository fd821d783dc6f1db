"""Run the filter over a log; write one JSON line per camera frame (or scan, for a
laser robot's log: a header with `map`) and print a summary."""

import json
import sys

from onboard.errors import ConfigError, LeggedMclError, LogError
from onboard.landmarks.field import load_field
from onboard.runtime.recorded import LogReplay, ScanLogReplay
from onboard.logs.log_format import read_log

from tools.common import add_filter_options, calibration, filter_config
from tools.metrics import format_errors, pose_errors, time_to_localize

HELP = "run the filter over a log and write its estimates"


def add_arguments(p):
    p.add_argument("log", metavar="LOG")
    p.add_argument("--out", metavar="EST.jsonl", help="estimates, one JSON line per landmarks record ('-' for stdout)")
    p.add_argument("--field", help="use this field instead of the log's")
    p.add_argument("--map", metavar="YAML", help="a laser robot's log: use this map instead of the log's")
    add_filter_options(p)


def estimate_line(step) -> str:
    e = step.estimate
    return json.dumps({"t": round(step.t, 6), "x": round(e.x, 6), "y": round(e.y, 6),
                       "theta": round(e.theta, 6), "confidence": round(e.confidence, 6)})


def run(args):
    cfg = filter_config(args)
    cal = calibration(args)
    field = load_field(args.field) if args.field else None
    out = None
    if args.out == "-":
        out = sys.stdout
    elif args.out:
        try:
            out = open(args.out, "w")
        except OSError as e:
            raise LeggedMclError(f"{args.out}: cannot write: {e.strerror}") from None
    steps, replay, failure = [], None, None

    def emit(step):
        if step is not None:
            steps.append(step)
            if out is not None:
                out.write(estimate_line(step) + "\n")

    try:
        records = read_log(args.log)
        for rec in records:
            if replay is None:
                replay = _scan_replay(rec, args) if (args.map or "map" in rec) else LogReplay(rec, cfg, cal, args.seed, field)
                continue
            emit(replay.feed(rec))
        if replay is not None:
            emit(replay.finish())
    except (LogError, ConfigError) as e:
        failure = e
    finally:
        if out is not None and out is not sys.stdout:
            out.close()
    info = sys.stderr if out is sys.stdout else sys.stdout
    if isinstance(replay, ScanLogReplay):
        c = replay.localizer.counters()
        print(f"{args.log}: {len(steps)} scans ({c['scans_used']} used, {c['scans_skipped']} before the robot had "
              f"moved enough), {c['injected']} particles injected, {c['reseeded']} reseeded from reflections; "
              f"{replay.localizer.cfg.particles} particles, seed {args.seed}", file=info)
        _print_errors(steps, info)
    elif replay is not None:
        s = replay.localizer.stats
        print(f"{args.log}: {len(steps)} frames, {s.odometry} odometry records, {s.observations} observations "
              f"({s.rejected_observations} rejected), {s.reseeded} particles reseeded; "
              f"condition {cfg.condition}, {cfg.particles} particles, seed {args.seed}", file=info)
        if cfg.distance_correction and cal.is_identity:
            print("note: distance correction is on but no --calibration was given: distances stay uncorrected",
                  file=info)
        _print_errors(steps, info)
    if failure is not None:
        kept = f"; the {len(steps)} estimates before it were written to {args.out}" if args.out and args.out != "-" else ""
        raise LogError(f"{failure}{kept}")
    return 0


def _print_errors(steps, info):
    pos, ang = pose_errors(steps)
    if len(pos):
        print(format_errors(pos, ang), file=info)
        t_loc = time_to_localize(steps)
        print("localized (within 20 cm and 10 deg) after "
              + (f"{t_loc:.2f} s" if t_loc is not None else "never"), file=info)


def _scan_replay(header, args):
    """The laser localizer for a log whose header names a map (or --map): the
    robot config's [scan] table, --particles and --seed applied."""
    import dataclasses

    from onboard.runtime.config import load_robot_config
    from onboard.laser.occupancy_map import load_map

    cfg = load_robot_config(args.config).scan
    if args.particles is not None:
        if args.particles < 1:
            raise ConfigError(f"--particles must be >= 1, got {args.particles}")
        cfg = dataclasses.replace(cfg, particles=args.particles)
    map_path = args.map or header.get("map")
    if not isinstance(map_path, str):
        raise LogError(f"{args.log}: header: 'map' must be a map YAML path")
    return ScanLogReplay(load_map(map_path), cfg, args.seed)
