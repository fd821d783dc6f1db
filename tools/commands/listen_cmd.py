"""Subscribe to a robot's telemetry (docs/telemetry.md) and print a live
summary once a second: the pose, the loop's timing and counters, and how many
messages of each topic arrived. A line starts with STALE when no pose has
arrived for `--stale` seconds (a robot that stopped, a dead link): its numbers
are the last ones known, not the robot's now."""

import math
import sys
import time

from onboard.errors import LeggedMclError
from onboard.runtime.telemetry import decode, subscriber


def add_arguments(p):
    p.add_argument("endpoint", metavar="URL", help="the robot's PUB endpoint, e.g. tcp://robot:5556")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--every", type=float, default=1.0, help="seconds between summary lines")
    p.add_argument("--stale", type=float, default=2.0, help="seconds without a pose before the data is marked stale")


def summary(counts, last, bad, pose_age=None, stale=2.0):
    """One line; `pose_age` seconds since the last pose (None: none yet)."""
    parts = []
    if pose_age is None or pose_age > stale:
        parts.append("STALE: no pose yet" if pose_age is None else f"STALE: no pose for {pose_age:.1f} s")
    pose = last.get("pose")
    if pose:
        parts.append(f"pose {pose.get('x', math.nan):+.3f} {pose.get('y', math.nan):+.3f} m "
                     f"{pose.get('theta', math.nan):+.3f} rad conf {pose.get('confidence', math.nan):.2f}")
    st = last.get("stats")
    if st:
        parts.append(f"cycle {st.get('total_ms_median', math.nan):.2f} ms median {st.get('total_ms_p99', math.nan):.2f} p99, "
                     f"overruns {st.get('overruns', 0)}, mem {st.get('memory_mb', math.nan):.1f} MB")
        if "serial_link_alive" in st:
            parts.append(f"serial link {'up' if st['serial_link_alive'] else 'DOWN'}, outages {st.get('serial_outages', 0)}")
    parts.append("msgs " + " ".join(f"{k}={v}" for k, v in sorted(counts.items())))
    if bad:
        parts.append(f"bad {bad}")
    return "; ".join(parts)


def run(args):
    if args.every <= 0 or args.stale <= 0 or (args.seconds is not None and args.seconds <= 0):
        raise LeggedMclError("--every, --stale and --seconds must be > 0")
    sock = subscriber(args.endpoint, hwm=1000)
    counts, last, bad = {}, {}, 0
    start = next_line = time.monotonic()
    pose_at = None

    def line():
        return summary(counts, last, bad, None if pose_at is None else time.monotonic() - pose_at, args.stale)

    try:
        while args.seconds is None or time.monotonic() - start < args.seconds:
            if sock.poll(100):
                try:
                    topic, payload, _ = decode(sock.recv_multipart())
                    counts[topic] = counts.get(topic, 0) + 1
                    last[topic] = payload
                    if topic == "pose":
                        pose_at = time.monotonic()
                except ValueError:
                    bad += 1
            if time.monotonic() >= next_line:
                next_line += args.every
                print(line(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sock.close(0)
    print(line())
    if not counts:
        print(f"no telemetry received from {args.endpoint}", file=sys.stderr)
        return 1
    return 0
