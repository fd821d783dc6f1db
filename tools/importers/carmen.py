"""CARMEN log files to our log records (off-board).

Read: `FLASER` (front laser: n ranges, the laser's pose x y theta, the robot's
odometry pose, timestamp, host, logger timestamp), `ROBOTLASER1` (start angle,
field of view, resolution, max range, accuracy, remission mode, n ranges, the
remissions, the laser's pose, the robot's pose, tv rv, safety distances, turn
axis, timestamp ...), `ODOM` (x y theta tv rv accel timestamp ...) and `PARAM
robot_frontlaser_offset`. Everything else (NEFF, SYNC, TRUEPOS, comments) is
skipped and counted.

Written:
- `odometry`: the step between consecutive ODOM poses, in the robot's frame at
  the first (dx forward, dy left, dtheta);
- `scan`: the ranges, a reading at the log's maximum (the scanner's "no
  return") as 0; the angles FLASER implies (a 180 degree field of view: -90
  degrees first, pi / n apart for 180 or 360 readings, pi / (n - 1) for 181 or
  361, as CARMEN guesses them) or ROBOTLASER1 states;
- `truth`: the scan's robot pose, when the log follows the corrected-log
  convention: each scan line carries its SLAM-corrected pose and the ODOM chain
  restarts from it (an ODOM at exactly the last scan's pose, its clock not after
  it: that restart is not a step). A raw log's scan poses are odometry, not truth.
- clocks that step back are held at the last time, and counted.
The laser's mounting offset (the laser's pose seen from the robot's) goes to the
header's robot config (`scan.model.laser_pose`), with the max range.
"""

import gzip
import math
from dataclasses import dataclass, field

from onboard.errors import LeggedMclError
from tools.importers.poses import monotonic as _monotonic, relative as _relative, wrap as _wrap


class CarmenError(LeggedMclError):
    """A CARMEN file that cannot be read (one line naming the file and line)."""


@dataclass
class CarmenImport:
    records: list = field(default_factory=list)  # odometry, scan and truth records, in time order
    laser_pose: tuple = (0.0, 0.0, 0.0)  # the scanner in the robot frame (m, m, rad)
    max_range: float = 0.0  # m: the log's largest reading (no return)
    corrected: bool = False  # the corrected-log convention was seen: scan poses are truth
    counts: dict = field(default_factory=dict)


def _open_text(path):
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise CarmenError(f"{path}: cannot read: {e.strerror}") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as e:
            raise CarmenError(f"{path}: not a readable gzip file ({e})") from None
    return raw.decode("ascii", errors="replace").splitlines()


def flaser_angles(n):
    """(angle_min, angle_increment) CARMEN assumes for an FLASER of n readings (rad)."""
    fov = math.pi
    inc = fov / (n - 1) if n in (181, 361) or n % 2 == 1 else fov / n
    return -fov / 2, inc


def read_carmen(path, truth="auto", scan_period=1.0):
    """A CARMEN log (plain or .gz) as a CarmenImport. `truth`: "auto" (the corrected-log
    convention decides), "yes" (scan poses are truth) or "no". A log whose clock cannot
    order its scans (some print Unix time to 6 digits: 10 s steps) is re-timed: scan k
    at k `scan_period` s, the odometry before it spread evenly since the scan before."""
    lines = _open_text(path)
    counts = {"scans": 0, "odometry": 0, "odometry_restarts": 0, "clock_steps_back": 0, "skipped_lines": 0}
    scans, odoms, front_offset = [], [], 0.0
    laser_pose = None
    for n, line in enumerate(lines, 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        kind = tok[0]
        try:
            if kind == "PARAM" and len(tok) >= 3 and tok[1] == "robot_frontlaser_offset":
                front_offset = float(tok[2])
            elif kind == "ODOM":
                x, y, th = (float(v) for v in tok[1:4])
                odoms.append((n, float(tok[7]), (x, y, th)))
                scans.append(None)  # keeps the order of the two kinds
            elif kind == "FLASER":
                k = int(tok[1])
                ranges = [float(v) for v in tok[2:2 + k]]
                lx, ly, lth = (float(v) for v in tok[2 + k:5 + k])
                t = float(tok[8 + k])
                a0, inc = flaser_angles(k)
                scans.append((n, t, ranges, a0, inc, (lx, ly, lth), None))
            elif kind == "ROBOTLASER1":
                a0, _fov, inc, max_r = (float(v) for v in tok[2:6])
                k = int(tok[8])
                ranges = [float(v) for v in tok[9:9 + k]]
                m = int(tok[9 + k])
                at = 10 + k + m
                lp = tuple(float(v) for v in tok[at:at + 3])
                rp = tuple(float(v) for v in tok[at + 3:at + 6])
                t = float(tok[at + 11])
                scans.append((n, t, ranges, a0, inc, lp, rp))
                laser_pose = laser_pose or _relative(rp, lp)
            else:
                counts["skipped_lines"] += 1
        except (ValueError, IndexError):
            raise CarmenError(f"{path}: line {n}: a malformed {kind} line") from None
    if laser_pose is None:
        laser_pose = (front_offset, 0.0, 0.0)
    out = CarmenImport(laser_pose=laser_pose, counts=counts)
    out.max_range = max((r for s in scans if s for r in s[2]), default=0.0)
    # one pass over both kinds, in file order
    events, oi = [], 0
    for s in scans:
        if s is None:
            events.append(["odom", list(odoms[oi])])
            oi += 1
        else:
            events.append(["scan", list(s)])
    scan_times = [ev[1][1] for ev in events if ev[0] == "scan"]
    ordered = sum(b > a for a, b in zip(scan_times, scan_times[1:]))
    if len(scan_times) > 2 and ordered < 0.9 * (len(scan_times) - 1):
        counts["retimed_at_scan_period_s"] = scan_period
        _retime(events, scan_period)
    last_t, last_scan_pose, prev_odom = None, None, None
    restarts = 0
    records = []
    for kind, ev in events:
        if kind == "odom":
            _, t, pose = ev
            if last_scan_pose is not None and prev_odom is not None and _same_pose(pose, last_scan_pose) \
                    and (last_t is None or t <= last_t):
                restarts += 1  # the corrected-log convention: the chain restarts from the scan's pose
                prev_odom = pose
                continue
            t, last_t = _monotonic(t, last_t, counts)
            if prev_odom is not None:
                dx, dy, dth = _relative(prev_odom, pose)
                records.append({"type": "odometry", "t": t, "dx": dx, "dy": dy, "dtheta": dth})
                counts["odometry"] += 1
            prev_odom = pose
        else:
            _, t, ranges, a0, inc, lp, rp = ev
            t, last_t = _monotonic(t, last_t, counts)
            robot = rp if rp is not None else _robot_of_laser(lp, laser_pose)
            last_scan_pose = lp if rp is None else rp
            if rp is None:
                last_scan_pose = robot  # FLASER: the ODOM chain restarts from the robot's pose
            no_return = out.max_range
            records.append({"type": "truth", "t": t, "x": robot[0], "y": robot[1], "theta": _wrap(robot[2])})
            records.append({"type": "scan", "t": t, "angle_min": a0, "angle_increment": inc,  # after its truth
                            "ranges": [0.0 if r >= no_return or not r > 0 else r for r in ranges],
                            "reflector": [0] * len(ranges)})
            counts["scans"] += 1
    counts["odometry_restarts"] = restarts
    out.corrected = restarts > 0
    keep_truth = truth == "yes" or (truth == "auto" and out.corrected)
    out.records = [r for r in records if keep_truth or r["type"] != "truth"]
    if counts["scans"] == 0:
        raise CarmenError(f"{path}: no FLASER or ROBOTLASER1 line: not a CARMEN laser log")
    return out


def _retime(events, period):
    """Scan k at k period (s); the ODOM lines before it spread evenly after the scan before
    (a chain restart, clock 0 in the log, keeps 0: it stays a restart)."""
    pending, k = [], 0
    for ev in events:
        if ev[0] == "odom":
            if ev[1][1] != 0:
                pending.append(ev)
            continue
        t0, t1 = (k - 1) * period, k * period
        for j, o in enumerate(pending, 1):
            o[1][1] = t0 + (t1 - t0) * j / len(pending) if k else t1
        ev[1][1] = t1
        pending, k = [], k + 1
    for j, o in enumerate(pending, 1):
        o[1][1] = (k - 1) * period + period * j / len(pending)


def _same_pose(a, b, tol=1e-6):
    return abs(a[0] - b[0]) <= tol and abs(a[1] - b[1]) <= tol and abs(_wrap(a[2] - b[2])) <= tol


def _robot_of_laser(laser, offset):
    """The robot's pose from its laser's pose and the laser's mounting offset."""
    th = laser[2] - offset[2]
    c, s = math.cos(th), math.sin(th)
    return laser[0] - c * offset[0] + s * offset[1], laser[1] - s * offset[0] - c * offset[1], th
