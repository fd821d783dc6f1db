"""Import other people's robot logs into our log format (docs/log-format.md).

`legged-mcl import carmen LOG[.gz] --out OUT.log`: a CARMEN log (FLASER,
ROBOTLASER1, ODOM; the corrected-log convention gives `truth`; see
tools/importers/carmen.py).

`legged-mcl import rosbag BAG --scan-topic /scan --odom-topic /odom
[--truth-topic T] --out OUT.log`: a ROS 1 bag or a ROS 2 bag (sqlite3 or MCAP)
of sensor_msgs/LaserScan, nav_msgs/Odometry and tf (tools/importers/rosbag.py;
the `rosbags` package, in the tools extra).

`legged-mcl import mrclam DATASET_DIR --robot N --out OUT.log`: one robot of
the UTIAS MRCLAM dataset (real range-bearing sightings of barcoded landmarks,
Vicon truth; tools/importers/mrclam.py): a legged-mcl log with the field inline
and metric distances (header `distances: "metric"`).

A laser log names no map unless `--map` gives one: build one with `legged-mcl map
from-log OUT.log`, then replay with `--map`.
"""

import os

from tools.common import atomic_path
from tools.importers.range_bearing import DEFAULT_BORDER


def _common(p):
    p.add_argument("--out", required=True, metavar="OUT.log")
    p.add_argument("--map", metavar="MAP.yaml", help="the map the log's robot ran in (recorded in the header)")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")


def add_arguments(p):
    sub = p.add_subparsers(dest="format", metavar="FORMAT")
    sub.required = True
    c = sub.add_parser("carmen", help="a CARMEN log (plain or .gz)", description=__doc__)
    c.add_argument("log", metavar="LOG")
    c.add_argument("--truth", choices=("auto", "yes", "no"), default="auto",
                   help="scan poses as truth: auto when the log follows the corrected-log convention")
    c.add_argument("--scan-period", type=float, default=1.0, metavar="S",
                   help="seconds between scans when the log's clock cannot order them (default 1)")
    _common(c)
    b = sub.add_parser("rosbag", help="a ROS 1 or ROS 2 bag (sqlite3 or MCAP)", description=__doc__)
    b.add_argument("log", metavar="BAG")
    b.add_argument("--scan-topic", default="/scan")
    b.add_argument("--odom-topic", default="/odom")
    b.add_argument("--truth-topic", help="poses to record as truth (Odometry, PoseStamped, PoseWithCovarianceStamped)")
    _common(b)
    m = sub.add_parser("mrclam", help="one robot of a UTIAS MRCLAM dataset (range-bearing landmarks, Vicon truth)",
                       description=__doc__)
    m.add_argument("log", metavar="DATASET_DIR", help="the dataset's folder (.dat files, or the same gzipped)")
    m.add_argument("--robot", type=int, required=True, metavar="N", help="the robot, 1-5")
    m.add_argument("--out", required=True, metavar="OUT.log")
    m.add_argument("--border", type=float, default=DEFAULT_BORDER, metavar="M",
                   help=f"carpet beyond the landmarks' bounding box, where the robot may be (default {DEFAULT_BORDER:g} m)")
    m.add_argument("--frame-period", type=float, metavar="S", help="the camera's frame period, for the empty frames "
                   "the dataset leaves out (default: the median interval between frames that saw something)")
    m.add_argument("--no-empty-frames", action="store_true", help="only the frames that saw something")
    m.add_argument("--force", action="store_true", help="replace OUT if it exists")


def run(args):
    if args.format == "mrclam":
        return import_mrclam(args)
    if args.format == "carmen":
        from tools.importers.carmen import read_carmen

        imp = read_carmen(args.log, truth=args.truth, scan_period=args.scan_period)
        records, laser_pose, max_range, counts = imp.records, imp.laser_pose, imp.max_range, imp.counts
    else:
        from tools.importers.rosbag import read_rosbag

        records, laser_pose, max_range, counts = read_rosbag(args.log, args.scan_topic, args.odom_topic,
                                                             args.truth_topic)
    write_imported(args, records, laser_pose, max_range, counts)
    print(f"wrote {args.out}: {counts['scans']} scans, {counts['odometry']} odometry steps, "
          f"{'truth' if any(r['type'] == 'truth' for r in records) else 'no truth'}; "
          f"max range {max_range:g} m (no return), laser at {tuple(round(v, 3) for v in laser_pose)}"
          + (f"; {counts['clock_steps_back']} clock steps back held" if counts["clock_steps_back"] else "")
          + (f"; re-timed at {counts['retimed_at_scan_period_s']:g} s per scan (the log's clock cannot order its "
             "scans)" if "retimed_at_scan_period_s" in counts else ""))
    return 0


def write_imported(args, records, laser_pose, max_range, counts):
    """The imported log: a header (docs/log-format.md, "An imported log") and the records,
    written beside OUT and renamed into place (an existing OUT only with --force)."""
    from onboard.logs.log_format import LOG_VERSION, LogWriter

    scans = [r["t"] for r in records if r["type"] == "scan"]
    rate = (len(scans) - 1) / (scans[-1] - scans[0]) if len(scans) > 1 and scans[-1] > scans[0] else None
    header = {"type": "header", "t": records[0]["t"], "version": LOG_VERSION, "source": args.format,
              "map": os.path.abspath(args.map) if args.map else "", "imported_from": os.path.basename(args.log),
              "import": counts,
              "robot": {"scan": {"model": {"laser_pose": list(laser_pose), "max_range": max_range}}}}
    if rate:
        header["rate"] = rate  # scans per second: a replay's loop runs at it
    with atomic_path(args.out, force=args.force) as tmp, LogWriter(tmp) as w:
        w.write(header)
        for rec in records:
            w.write(rec)


def import_mrclam(args):
    """`import mrclam`: one robot's files to one log, written beside OUT and renamed into place."""
    from onboard.errors import LeggedMclError
    from onboard.logs.log_format import LogWriter
    from tools.importers.mrclam import read_mrclam
    from tools.importers.range_bearing import to_log

    if not args.border >= 0:
        raise LeggedMclError(f"--border must be >= 0 m, got {args.border:g}")
    if args.frame_period is not None and not args.frame_period > 0:
        raise LeggedMclError(f"--frame-period must be > 0 s, got {args.frame_period:g}")
    data = read_mrclam(args.log, args.robot)
    header, records = to_log(data, border=args.border, frame_period=args.frame_period,
                             empty_frames=not args.no_empty_frames, source="mrclam",
                             imported_from=f"{os.path.basename(os.path.normpath(args.log))}/Robot{args.robot}")
    with atomic_path(args.out, force=args.force) as tmp, LogWriter(tmp) as w:
        w.write(header)
        for rec in records:
            w.write(rec)
    c = header["import"]
    print(f"wrote {args.out}: {c['frames_with_sightings']} frames with {c['observations']} sightings "
          f"(+{c['empty_frames']} empty frames at {1.0 / header['rate']:.3f} s), {c['odometry']} odometry steps from "
          f"{c['velocity_rows']} velocity rows, truth at every frame; dropped: {c['other_robot_sightings']} sightings "
          f"of other robots, {c['unknown_barcodes']} of unknown barcodes, "
          f"{c['sightings_outside_truth_or_odometry']} outside the time with truth and odometry; field origin at "
          f"({header['field_offset'][0]:.3f}, {header['field_offset'][1]:.3f}) m of the dataset's frame")
    return 0
