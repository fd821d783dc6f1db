"""Import other people's robot logs into our log format (docs/log-format.md).

`legged-mcl import carmen LOG[.gz] --out OUT.log`: a CARMEN log (FLASER,
ROBOTLASER1, ODOM; the corrected-log convention gives `truth`; see
tools/importers/carmen.py).

`legged-mcl import rosbag BAG --scan-topic /scan --odom-topic /odom
[--truth-topic T] --out OUT.log`: a ROS 1 bag or a ROS 2 bag (sqlite3 or MCAP)
of sensor_msgs/LaserScan, nav_msgs/Odometry and tf (tools/importers/rosbag.py;
the `rosbags` package, in the tools extra).

The log names no map unless `--map` gives one: build one with `legged-mcl map
from-log OUT.log`, then replay with `--map`.
"""

import os

from tools.common import atomic_path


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


def run(args):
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
