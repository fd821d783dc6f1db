"""The record types of the log format (docs/log-format.md), named once.

Inputs are what a HAL backend delivers and the filter reads; outputs are what
the runtime writes about its own run, which a replay reads to check itself.
"""

import math

HEADER = "header"
# inputs: from the HAL
ODOMETRY = "odometry"  # dx, dy, dtheta: the walk engine's body-frame increment
JOINTS = "joints"  # joint angles, accelerometer, foot loads
LANDMARKS = "landmarks"  # one camera frame's observations
FRAME = "frame"  # one camera frame's pixels (vision turns it into landmarks)
SCAN = "scan"  # one laser scan
TRUTH = "truth"  # ground truth (a simulator's, or a motion-capture rig's)
DISTURBANCE = "disturbance"  # a simulator's kick, kidnap, fall or pick-up (for plots)
# inputs: from the control channel (recorded so that a replay applies them where the robot did)
CONTROL = "control"  # cmd: set_pose (x, y, theta), relocalize, set_condition (condition)
# outputs: the runtime's own
ESTIMATE = "estimate"  # the estimate after a sensor record: x, y, theta, confidence
STATS = "stats"  # the loop's timing and counters
PARTICLES = "particles"  # state: a snapshot of the localizer (its particle set, generator, fits): Localizer.state()
ERROR = "error"  # a bug caught by the last-resort handler: where, traceback
INVALID = "invalid"  # a record that would not read back, kept as evidence (reason)
RECORDING = "recording"  # the trailer: written, dropped, invalid
GAP = "gap"  # recording resumed after a write error (a full disk): dropped (records missing here), reason

SENSOR_RECORDS = (LANDMARKS, FRAME, SCAN)  # one camera frame or scan: each can give an estimate
OUTPUT_RECORDS = (ESTIMATE, STATS, ERROR, PARTICLES)  # the runtime writes these itself; it never re-records a log's
RECORDER_RECORDS = (RECORDING, GAP)  # a recorder's words about its own file: a replay's recording has its own
CONTROL_COMMANDS = ("set_pose", "relocalize", "set_condition")  # the control requests that change the filter


def is_finite_number(value) -> bool:
    """A finite int or float, not a boolean (what a record's numeric fields must be)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def is_landmark_id(value) -> bool:
    """Landmark ids are non-empty strings or integers (not booleans)."""
    return (isinstance(value, str) and value != "") or (isinstance(value, int) and not isinstance(value, bool))
