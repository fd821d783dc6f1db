"""Occupancy maps in map_server form.

`legged-mcl map from-log LOG --resolution 0.05 --out MAP.yaml`: ray-casts the
log's scans from the poses it records (`truth`, or the robot's `estimate`s
with `--poses estimate`) into hit and miss counts, and writes MAP.yaml +
MAP.pgm as map_saver does (tools/mapping/occupancy_grid.py). `--scans
even|odd` takes every other scan (build from one half, localize on the other).
"""

import os

from onboard.errors import LeggedMclError
from tools.common import atomic_path


def add_arguments(p):
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    f = sub.add_parser("from-log", help="build a map from a log's scans and poses", description=__doc__)
    f.add_argument("log", metavar="LOG")
    f.add_argument("--out", required=True, metavar="MAP.yaml")
    f.add_argument("--resolution", type=float, default=0.05, help="m per cell (default 0.05)")
    f.add_argument("--poses", choices=("truth", "estimate"), default="truth")
    f.add_argument("--scans", choices=("all", "even", "odd"), default="all")
    f.add_argument("--occupied-thresh", type=float, default=0.65)
    f.add_argument("--free-thresh", type=float, default=0.196)
    f.add_argument("--force", action="store_true", help="replace MAP.yaml and its image if they exist")


def log_views(path, poses="truth", scans="all"):
    """(views for build_grid, max range) of a log: each scan with the pose record at its time."""
    from onboard.logs.log_format import LogReader
    from onboard.runtime.settings import settings_from_header
    from tools.mapping.occupancy_grid import scan_points

    reader = LogReader(path)
    cfg = settings_from_header(reader.header, str(path)).robot.scan.model
    views, pending, last_pose, k = [], None, None, 0
    for rec in reader:  # a scan takes the pose record of its own time, before it (truth) or after it (estimate)
        kind = rec.get("type")
        if kind == "scan":
            take = scans == "all" or (k % 2 == 0) == (scans == "even")
            k += 1
            pending = None
            if take and last_pose is not None and last_pose[0] == rec["t"]:
                views.append(scan_points(last_pose[1], rec, cfg.laser_pose, cfg.max_range))
            elif take:
                pending = rec
        elif kind == poses:
            last_pose = (rec["t"], (rec["x"], rec["y"], rec["theta"]))
            if pending is not None and rec["t"] >= pending["t"]:
                views.append(scan_points(last_pose[1], pending, cfg.laser_pose, cfg.max_range))
                pending = None
    return views, cfg.max_range


def run(args):
    from tools.mapping.occupancy_grid import build_grid, trinary_image, write_map

    if not args.resolution > 0:
        raise LeggedMclError(f"--resolution must be > 0, got {args.resolution}")
    if not 0 <= args.free_thresh < args.occupied_thresh < 1:
        raise LeggedMclError("thresholds must satisfy 0 <= --free-thresh < --occupied-thresh < 1")
    views, _ = log_views(args.log, args.poses, args.scans)
    if not views:
        raise LeggedMclError(f"{args.log}: no scan followed by a '{args.poses}' pose at its time: nothing to map")
    hits, misses, origin = build_grid(views, args.resolution)
    image = trinary_image(hits, misses, args.occupied_thresh, args.free_thresh)
    pgm = os.path.splitext(args.out)[0] + ".pgm"
    with atomic_path(pgm, force=args.force) as tmp_pgm, atomic_path(args.out, force=args.force) as tmp_yaml:
        write_map(tmp_yaml, tmp_pgm, os.path.basename(pgm), image, args.resolution, origin, args.occupied_thresh,
                  args.free_thresh)
    h, w = image.shape
    print(f"wrote {args.out} and {pgm}: {w}x{h} cells at {args.resolution} m from {len(views)} scans; "
          f"occupied {int((image == 0).sum())}, free {int((image == 254).sum())} cells")
    return 0
