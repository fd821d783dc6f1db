"""ROS bags to our log records (off-board; the `rosbags` package, no ROS install).

ROS 1 bags and ROS 2 bags (sqlite3 or MCAP storage) through `rosbags`'
AnyReader. Read:
- `sensor_msgs/LaserScan` on the scan topic: angle_min, angle_increment, the
  ranges (a reading outside [range_min, range_max] or not finite: no return, 0);
- `nav_msgs/Odometry` on the odometry topic: the step between consecutive
  poses in the robot's frame at the first, as an `odometry` record;
- the truth topic (optional): `nav_msgs/Odometry`, `geometry_msgs/PoseStamped`
  or `PoseWithCovarianceStamped` poses as `truth`;
- `tf2_msgs/TFMessage` on /tf and /tf_static: the scanner's mounting, the
  transform from the odometry's child frame (base_link) to the scans' frame,
  when one is there (one hop).
Times are the messages' header stamps (s), held where they step back (counted).
"""

from pathlib import Path

from onboard.errors import LeggedMclError
from tools.importers.poses import monotonic, relative, wrap, yaw


class RosbagError(LeggedMclError):
    """A bag that cannot be read, or that lacks what was asked for (one line)."""


def _stamp(msg):
    h = msg.header.stamp
    return float(h.sec) + 1e-9 * float(h.nanosec)


def _pose_of(msg):
    """(x, y, theta) of an Odometry, PoseStamped or PoseWithCovarianceStamped message."""
    p = msg.pose
    p = getattr(p, "pose", p)  # Odometry and PoseWithCovarianceStamped: pose.pose
    q = p.orientation
    return float(p.position.x), float(p.position.y), yaw(q.x, q.y, q.z, q.w)


def read_rosbag(path, scan_topic="/scan", odom_topic="/odom", truth_topic=None):
    """(records in time order, laser_pose, max_range, counts) of a bag."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise RosbagError("importing bags needs the `rosbags` package: pip install 'legged-mcl[tools]'") from None
    counts = {"scans": 0, "odometry": 0, "truth": 0, "clock_steps_back": 0}
    wanted = {scan_topic: "scan", odom_topic: "odom", "/tf": "tf", "/tf_static": "tf"}
    if truth_topic:
        wanted[truth_topic] = "truth"
    events, transforms = [], {}
    try:
        with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            topics = {c.topic for c in reader.connections}
            for topic in (scan_topic, odom_topic, truth_topic):
                if topic and topic not in topics:
                    raise RosbagError(f"{path}: no topic {topic} (the bag has {', '.join(sorted(topics)) or 'none'})")
            connections = [c for c in reader.connections if c.topic in wanted]
            for conn, _t, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, conn.msgtype)
                kind = wanted[conn.topic]
                if kind == "tf":
                    for tr in msg.transforms:
                        r = tr.transform.rotation
                        transforms[(tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))] = (
                            float(tr.transform.translation.x), float(tr.transform.translation.y),
                            yaw(r.x, r.y, r.z, r.w))
                else:
                    events.append((_stamp(msg), kind, msg))
    except RosbagError:
        raise
    except Exception as e:  # rosbags raises its own types for damaged or unknown bags
        raise RosbagError(f"{path}: cannot read the bag ({type(e).__name__}: {e})") from None
    events.sort(key=lambda e: e[0])
    records, last_t, prev, laser_pose, max_range = [], None, None, None, 0.0
    base = next((m.child_frame_id.lstrip("/") for _, k, m in events if k == "odom"), "base_link")
    for t, kind, msg in events:
        t, last_t = monotonic(t, last_t, counts)
        if kind == "odom":
            pose = _pose_of(msg)
            if prev is not None:
                dx, dy, dth = relative(prev, pose)
                records.append({"type": "odometry", "t": t, "dx": dx, "dy": dy, "dtheta": dth})
                counts["odometry"] += 1
            prev = pose
        elif kind == "truth":
            x, y, th = _pose_of(msg)
            records.append({"type": "truth", "t": t, "x": x, "y": y, "theta": wrap(th)})
            counts["truth"] += 1
        else:
            lo, hi = float(msg.range_min), float(msg.range_max)
            max_range = max(max_range, hi)
            ranges = [float(r) if lo <= r <= hi and r == r else 0.0 for r in msg.ranges.tolist()]
            records.append({"type": "scan", "t": t, "angle_min": float(msg.angle_min),
                            "angle_increment": float(msg.angle_increment), "ranges": ranges,
                            "reflector": [0] * len(ranges)})
            counts["scans"] += 1
            if laser_pose is None:
                laser_pose = transforms.get((base, msg.header.frame_id.lstrip("/")))
    if counts["scans"] == 0:
        raise RosbagError(f"{path}: no LaserScan message on {scan_topic}")
    return records, laser_pose or (0.0, 0.0, 0.0), max_range, counts
