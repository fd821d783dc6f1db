"""The one path from records to the filter: HAL records (live, or read from a
log) in, localizer driven, estimates out. The runtime on the robot and every
off-board replay, viewer, export, plot, experiment and calibration feed their
records through a `Driver`, so a replay of a robot's log is the robot's run.

`feed(record)` per record, in order:
  validate    the log format's checks (onboard.logs.log_format.validate_record): a
              record that fails them is counted in `bad_records` and skipped (not
              checked again when `validated` says its source already did: a log's
              reader, a backend whose `validated` is True)
  safety      joints -> the safety monitor; while fallen or lifted, odometry and
              sensor records are not used (`paused_records`); its events reset or
              spread the particles
  odometry    the walk engine's `odometry` records (a step beyond what the robot can
              do in one record, [runtime] max_odometry_step / max_odometry_turn, is a
              bad record), or leg odometry from `joints`
  vision      camera `frame` records -> observations (the head angles from the
              latest joints when the frame has none)
  sense       the localizer's sensor records (`landmarks`, or `scan`) -> estimate
  control     `control` records: set_pose, relocalize, set_condition
It returns a `Step` for each sensor record, None for the others. A particle set
that is no longer finite after a sensor update (which bounded inputs should never
allow) is reset to global localization and counted (`nonfinite_resets`): the
robot must never act on, or report, a NaN pose.

Errors: only the documented, typed ones (LogError for a record, FrameError for
a frame, ConfigError for a control request) count as bad records. Anything
else is a bug in our code: `feed_safely`, the last resort that the loop and
every replay feed through, counts it in `internal_errors` and keeps its
traceback for the log and telemetry, and the records after it go on.
"""

import math
import time
import traceback
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from onboard.runtime.odometry_calibration import IDENTITY_ODOMETRY
from onboard.runtime.safety import STATES as SAFETY_STATES
from onboard.errors import ConfigError, LogError
from onboard.logs import records as R
from onboard.logs.log_format import ANGLE_LIMIT, LENGTH_LIMIT, validate_record
from onboard.vision.detector import FrameError

SAFETY_EVENTS_KEPT = 16  # safety events the loop has not said yet (a replay never says them: the oldest go)
ERRORS_KEPT = 32  # kinds of internal error whose tracebacks are written out; more are only counted
GETUP_SPREAD_XY = 0.05  # m: a get-up moves the body a little, and turns it (SafetyConfig.getup_heading_sigma)


@dataclass(frozen=True)
class Step:
    """The outcome of one sensor record."""

    t: float  # s, the record's time
    estimate: object  # onboard.filter.estimate.Estimate
    truth: tuple | None  # (x, y, theta) the latest truth record said, or None
    observations: list  # the landmark observations the filter was given (camera frames: vision's)
    record: dict  # the sensor record itself (a scan, for viewers)


class Driver:
    """Feeds one localizer (onboard.filter.interface.Localizer). `field` is the
    legged robot's field (None for a laser robot); `camera` a CameraReader for
    `frame` records; `leg_odometry` a LegOdometry when odometry comes from the
    joints; `safety` a SafetyMonitor or None; `max_step` (m) and `max_turn` (rad)
    the most one odometry record may move and turn; `odometry` the odometry
    calibration applied to every increment (onboard.runtime.odometry_calibration)."""

    def __init__(self, localizer, field=None, camera=None, leg_odometry=None, safety=None, max_step=1.0,
                 max_turn=math.pi, odometry=IDENTITY_ODOMETRY):
        self.loc = localizer
        self.odometry = odometry
        self.max_step, self.max_turn = max_step, max_turn
        self.field = field
        self.camera = camera
        self.leg_odometry = leg_odometry
        self.safety = safety
        self.estimate = localizer.estimate()
        self.truth = None
        self.head_angles = (0.0, 0.0)  # the latest joints' head pan and tilt: for frames that carry none
        self.last_frame = None  # the latest camera frame vision read (for the thumbnail)
        self.sensor_t = 0.0  # the time of the latest sensor update
        self.frames = 0  # sensor updates
        self.bad_records = 0
        self.paused_records = 0  # sensor and odometry records not used while fallen or lifted
        self.nonfinite_resets = 0  # particle sets that were no longer finite, reset
        self.vision_seconds = 0.0  # spent in vision, in total (the loop times its stages)
        self.errors = LastResort()  # bugs caught by feed_safely
        self.safety_events = deque(maxlen=SAFETY_EVENTS_KEPT)  # fell, lifted, got-up, put-down, lost: not yet said
        self.last_valid = False  # whether the latest record fed passed validation (the recorder need not check it again)
        self._index = 1  # records seen (validate_record's index: the header is 0, and never fed)

    # -- one record -----------------------------------------------------------------
    def feed(self, rec, validated=False):
        """One record; returns a Step for a sensor record, None otherwise.
        `validated`: it already passed validate_record where it came from.
        `last_valid` says afterwards whether it passed validation."""
        self.last_valid = False
        try:
            if not validated:
                validate_record(rec, self._index)
            self.last_valid = True
            kind = rec["type"]
            if kind in (R.ODOMETRY, R.LANDMARKS, R.FRAME, R.SCAN) and self.safety is not None and self.safety.paused:
                self.paused_records += 1  # fallen or lifted: what it senses now is not where it is
                return None
            if kind == R.JOINTS:
                self._joints(rec)
            elif kind == R.ODOMETRY:
                if self.leg_odometry is None:
                    self._odometry(rec)
            elif kind == R.FRAME:
                return self._sense(self._see(rec))
            elif kind in (R.LANDMARKS, R.SCAN):
                if kind != self.loc.sensor:
                    raise LogError(f"a {kind} record, but this localizer reads {self.loc.sensor} records")
                return self._sense(rec)
            elif kind == R.TRUTH:
                self.truth = (rec["x"], rec["y"], rec["theta"])
            elif kind == R.CONTROL:
                self.control(rec)
            # other records (header copies, disturbances, stats, estimates...) are not the filter's
        except (LogError, FrameError, ConfigError):
            self.bad_records += 1
        finally:
            self._index += 1
        return None

    def _odometry(self, rec):
        dx, dy, dtheta = rec["dx"], rec["dy"], rec["dtheta"]
        if math.hypot(dx, dy) > self.max_step or abs(dtheta) > self.max_turn:
            raise LogError(f"odometry at t={rec['t']:.3f}: a step of {math.hypot(dx, dy):.3g} m, {dtheta:.3g} rad is "
                           f"more than the robot can do in one record (max_odometry_step {self.max_step:g} m, "
                           f"max_odometry_turn {self.max_turn:g} rad)")
        self.loc.odometry(rec["t"], *self.odometry.apply(dx, dy, dtheta))

    def _joints(self, rec):
        joints, t = rec["joints"], rec["t"]
        if self.safety is not None:
            self._safety_event(self.safety.update(t, joints))
        self.head_angles = (joints.get("head_pan", self.head_angles[0]), joints.get("head_tilt", self.head_angles[1]))
        if self.leg_odometry is not None and not (self.safety is not None and self.safety.paused):
            d = self.leg_odometry.update(joints)
            if d is not None:
                self.loc.odometry(t, *self.odometry.apply(*d))

    def _see(self, rec):
        """Vision on a camera frame: the equivalent `landmarks` record."""
        if self.camera is None:
            raise FrameError("a camera frame, but this localizer has no field to see landmarks on")
        t0 = time.perf_counter()
        try:
            return self._vision(rec)
        finally:
            self.vision_seconds += time.perf_counter() - t0

    def _vision(self, rec):
        if "pan" not in rec:  # a camera-only backend: the head angles come from the joints
            rec = dict(rec, pan=self.head_angles[0], tilt=self.head_angles[1])
        observations = self.camera.observations(rec)
        if observations is None:
            raise FrameError(self.camera.last_error or "camera frame: unreadable")
        self.last_frame = rec
        return {"type": R.LANDMARKS, "t": rec["t"], "observations": observations}

    def _sense(self, rec):
        t = rec["t"]
        if not np.isfinite(self.loc.pf.pose).all():  # never weigh, act on or report a NaN pose
            self._reset_nonfinite()
        self.estimate = self.loc.sense(t, rec)
        if not (math.isfinite(self.estimate.x + self.estimate.y + self.estimate.theta + self.estimate.confidence)
                and np.isfinite(self.loc.pf.p).all()):
            self._reset_nonfinite()
        self.frames += 1
        self.sensor_t = t
        if self.safety is not None and self.loc.fit is not None:
            self._safety_event(self.safety.vision(t, self.loc.fit, self.estimate.confidence))
        return Step(t, self.estimate, self.truth, rec.get("observations", []), rec)

    def _reset_nonfinite(self):
        self.nonfinite_resets += 1
        self.reset(None)

    def feed_safely(self, rec, validated=False):
        """`feed` behind the last resort: a bug in our code (any exception `feed`
        does not document) must not stop the robot, nor a replay of its log.
        `errors` (a LastResort) counts it and keeps its traceback the first
        time that kind is seen, for the caller to write out."""
        try:
            return self.feed(rec, validated)
        except Exception as e:
            self.errors.caught(e)
            return None

    # -- resets ---------------------------------------------------------------------
    def _safety_event(self, event):
        """Act on a safety state change (onboard.runtime.safety), kept in `safety_events`
        for the loop to say (the latest SAFETY_EVENTS_KEPT)."""
        if event is not None:
            self.safety_events.append(event)
        if event == "got-up":
            self.loc.spread(GETUP_SPREAD_XY, self.safety.cfg.getup_heading_sigma)  # getting up turns the body
        elif event in ("put-down", "lost"):
            self.reset(None)  # put down (or moved) somewhere else: particles over the whole field

    def reset(self, pose, sigma_xy=None, sigma_theta=None):
        """The localizer reset (None: global localization; else a Gaussian cloud at pose,
        the localizer's default spread unless given), and its estimate at once."""
        spread = {k: v for k, v in (("sigma_xy", sigma_xy), ("sigma_theta", sigma_theta)) if v is not None}
        self.loc.reset(pose, **spread)
        self.estimate = self.loc.estimate()

    def control(self, rec):
        """A control-channel change as a record (onboard.logs.records.CONTROL_COMMANDS);
        ConfigError for a bad one, before anything changes."""
        cmd = rec.get("cmd")
        if cmd == "set_pose":
            pose = tuple(rec.get(k) for k in ("x", "y", "theta"))
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) <= limit
                       for v, limit in zip(pose, (LENGTH_LIMIT, LENGTH_LIMIT, ANGLE_LIMIT))):
                raise ConfigError(f"set_pose: x, y (|v| <= {LENGTH_LIMIT:g} m) and theta (|v| <= {ANGLE_LIMIT:.3g} rad) "
                                  "must be finite numbers")
            spread = [rec.get(k) for k in ("sigma_xy", "sigma_theta")]
            if not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 100)
                       for v in spread):
                raise ConfigError("set_pose: sigma_xy and sigma_theta, when given, must be numbers in [0, 100]")
            self.reset(tuple(float(v) for v in pose), *spread)
        elif cmd == "relocalize":
            self.reset(None)
        elif cmd == "set_condition":
            self.loc.set_condition(str(rec.get("condition")))
        else:
            raise ConfigError(f"unknown control command {cmd!r} (known: {', '.join(R.CONTROL_COMMANDS)})")

    # -- reporting ------------------------------------------------------------------
    def counters(self):
        out = {"frames": self.frames, "bad_records": self.bad_records, "internal_errors": self.errors.count,
               "nonfinite_resets": self.nonfinite_resets, **self.loc.counters()}
        if self.leg_odometry is not None:
            out["leg_odometry_unusable"] = self.leg_odometry.unusable
        if self.camera is not None:  # vision's rejections, by reason
            out.update(self.camera.counters())
        if self.safety is not None:
            out.update(safety_state=SAFETY_STATES.index(self.safety.state),
                       paused_records=self.paused_records, **self.safety.counts)
        return out


class LastResort:
    """What the last resort caught: every bug counted, the latest as one line, and
    the traceback of each kind (exception type and place) the first time it is
    seen, up to ERRORS_KEPT kinds, in `new` until the caller writes them out."""

    def __init__(self):
        self.count = 0
        self.last = None  # one line: type, file:line, message
        self.new = []  # (one line, traceback text) not yet written out
        self._seen = set()

    def caught(self, exc):
        self.count += 1
        tb = traceback.extract_tb(exc.__traceback__)
        where = f"{tb[-1].filename}:{tb[-1].lineno}" if tb else "?"
        self.last = f"{type(exc).__name__} at {where}: {exc}"
        key = (type(exc).__name__, where)
        if key not in self._seen and len(self._seen) < ERRORS_KEPT:
            self._seen.add(key)
            self.new.append((self.last, "".join(traceback.format_exception(exc))))

    def take(self):
        """The new tracebacks, once."""
        new, self.new = self.new, []
        return new


def estimate_record(step):
    """The `estimate` record the runtime writes after a sensor record."""
    e = step.estimate
    return {"type": R.ESTIMATE, "t": step.t, "x": float(e.x), "y": float(e.y), "theta": float(e.theta),
            "confidence": float(e.confidence)}


ESTIMATE_KEYS = ("x", "y", "theta", "confidence")


def same_estimate(step, rec) -> bool:
    """Whether a replayed step reproduces a recorded `estimate` record, bit for bit."""
    mine = estimate_record(step)
    return rec.get("t") == mine["t"] and all(rec.get(k) == mine[k] for k in ESTIMATE_KEYS)


def replay(driver, records):
    """Feed `records` (a log after its header) to `driver`; yield (record, step) for
    each, step None for all but sensor records. A step whose truth record follows
    at the same time (the pose a simulated scan was taken from) is given that truth."""
    pending = None
    for rec in records:
        step = driver.feed_safely(rec)
        if pending is not None:
            if isinstance(rec, dict) and rec.get("type") == R.TRUTH and rec.get("t") == pending[1].t:
                pending = (pending[0], replace(pending[1], truth=driver.truth))
            yield pending
            pending = None
        if step is not None:
            pending = (rec, step)
        else:
            yield rec, None
    if pending is not None:
        yield pending


def sensor_steps(driver, records):
    """The Steps of `records` (a log after its header) fed to `driver`."""
    return (step for _, step in replay(driver, records) if step is not None)
