"""The on-board loop: read the HAL, localize, act, publish, record; at a fixed rate.

One `cycle()`:
  hal        backend.poll(): the records that arrived (odometry, joints, landmarks, frames...)
  vision     camera frames -> landmark observations (onboard.vision.detector), when the camera gives frames
  filter     odometry -> localizer.odometry, landmarks -> localizer.landmarks,
             scans -> localizer.scan (a ScanLocalizer: laser localization in a map)
  behaviour  the task's walk command and the head scanner's pan -> backend
  telemetry  pose (and truth when known) every cycle; particles, stats and static at their rates
  recording  every HAL record into the recorder's queue (never blocks), and a
             `stats` record at the stats rate
`run()` paces cycles with `FixedRate` (absolute deadlines, overruns skipped),
runs the garbage collector in the slack after a cycle instead of inside one,
and stops on `stop()`, SIGINT/SIGTERM (see `install_signal_handlers`) or when
a finite backend (a replay) is finished. Nothing a sensor sends can stop it:
a record the filter cannot use is counted (`bad_records`) and skipped; an
exception from the backend is counted (`hal_errors`) and the cycle goes on.
"""

import gc
import math
import os
import resource
import signal
import time
from collections import deque

import numpy as np

from onboard.behaviour.behaviour import HeadScanner, make_task
from onboard.runtime.fixed_rate import FixedRate
from onboard.runtime.leg_odometry import LegGeometry, LegOdometry
from onboard.runtime.telemetry import observations_payload, particles_payload, pose_payload, thumbnail_payload
from onboard.vision.detector import CameraReader, frame_from_record

STAGES = ("hal", "vision", "filter", "behaviour", "telemetry", "recording")
TIMING_WINDOW = 1024  # cycles of per-stage timings kept for percentiles
GC_SLACK = 0.004  # s: collect the young generation after a cycle only with this much time left
GC_FULL_EVERY = 900  # cycles between full collections (each also needs GC_FULL_SLACK)
GC_FULL_SLACK = 0.015  # s
THUMBNAIL_STEP = 4  # the `thumbnail` telemetry keeps every 4th pixel each way (52 x 40)


class Runtime:
    def __init__(self, backend, localizer, runtime_cfg, behaviour_cfg, telemetry=None, recorder=None,
                 clock=time.monotonic, sleep=time.sleep, static=None, legs=None, vision=None, control=None,
                 record_header=None, safety=None):
        self.backend, self.loc = backend, localizer
        self.cfg, self.behaviour_cfg = runtime_cfg, behaviour_cfg
        self.telemetry, self.recorder = telemetry, recorder
        self.control = control  # an onboard.runtime.control.ControlServer, or None (closed)
        self.safety = safety  # an onboard.runtime.safety.SafetyMonitor, or None
        self.paused_records = 0  # sensor records not used while fallen or lifted
        self.record_header = record_header  # for recordings started over the control channel
        self.clock, self.sleep = clock, sleep
        self.static = static or {}
        self.field = getattr(localizer, "field", None)  # None for laser localization in a map
        self.task = make_task(runtime_cfg.task, self.field, behaviour_cfg, bounds=localizer.bounds)
        self.head = HeadScanner(behaviour_cfg)
        # camera frames -> observations (vision); only on a field
        self.camera = CameraReader(self.field, vision) if self.field is not None else None
        self.last_frame = None  # the latest camera frame record vision read (for the thumbnail)
        self.head_angles = (0.0, 0.0)  # the latest joints' head pan and tilt: for frames that carry none
        # odometry from leg joints instead of the walk engine's records (legs: a LegGeometry)
        self.leg_odometry = LegOdometry(legs or LegGeometry()) if runtime_cfg.odometry == "legs" else None
        self.estimate = localizer.estimate()
        self.estimates = None  # set to a list to collect (t, x, y, theta) per camera frame (tests, bench)
        self.truth = None
        self.cycles = 0
        self.frames = 0
        self.bad_records = 0
        self.hal_errors = 0
        self.telemetry_errors = 0
        self.timings = {s: deque(maxlen=TIMING_WINDOW) for s in STAGES + ("total", "gc")}
        self.rate = None  # the FixedRate of `run`
        self._stop = False
        self._t0 = clock()
        self._next_particles = self._next_stats = self._next_static = self._next_thumbnail = 0.0
        self.sensor_t = 0.0

    # -- one cycle ---------------------------------------------------------------
    def cycle(self):
        t_start = time.perf_counter()
        marks = [t_start]
        try:
            records = self.backend.poll()
        except Exception:  # a backend bug or device failure must not stop the robot: counted
            records = []
            self.hal_errors += 1
        marks.append(time.perf_counter())

        inputs = [self._see(rec) if isinstance(rec, dict) and rec.get("type") == "frame" else rec for rec in records]
        marks.append(time.perf_counter())

        frame = None
        for rec in inputs:
            if rec is None:  # a camera frame vision could not read (counted)
                continue
            obs = self._feed(rec)
            frame = obs if obs is not None else frame
        marks.append(time.perf_counter())

        if self.control is not None:
            self.control.serve(self._command)
        now = self.clock() - self._t0
        command = self.task.command((self.estimate.x, self.estimate.y, self.estimate.theta))
        self.backend.walk(*command)
        self.backend.head(self.head.pan(now))
        marks.append(time.perf_counter())

        stats = None
        if now >= self._next_stats and (self.telemetry is not None or self.recorder is not None):
            self._next_stats = now + 1.0 / self.cfg.stats_rate
            stats = self.stats()
        if self.telemetry is not None:
            try:
                self._publish(now, frame, stats)
            except Exception:  # telemetry must never stop the robot: counted
                self.telemetry_errors += 1
        marks.append(time.perf_counter())

        if self.recorder is not None:
            for rec in records:  # what the HAL delivered, frames included (a replayed log's stats are not ours)
                if not (isinstance(rec, dict) and rec.get("type") == "stats"):
                    self.recorder.put(rec)
            if stats is not None:  # the loop's own timing, for viewers and plots of the log
                self.recorder.put({"type": "stats", "t": self.sensor_t, "stats": stats})
        marks.append(time.perf_counter())

        for stage, a, b in zip(STAGES, marks, marks[1:]):
            self.timings[stage].append(b - a)
        self.timings["total"].append(marks[-1] - t_start)
        self.cycles += 1

    def _see(self, rec):
        """Vision on a camera `frame` record: a `landmarks` record for the filter, or None
        for a malformed frame (counted as a bad record)."""
        if self.camera is None:  # no field to see landmarks on
            self.bad_records += 1
            return None
        if "pan" not in rec:  # a camera-only backend: the head angles come from the joints
            rec = dict(rec, pan=self.head_angles[0], tilt=self.head_angles[1])
        observations = self.camera.observations(rec)
        if observations is None:
            self.bad_records += 1
            return None
        self.last_frame = rec
        return {"type": "landmarks", "t": rec["t"], "observations": observations}

    def _feed(self, rec):
        """Give one HAL record to the filter; returns the observations of a camera frame."""
        kind = rec.get("type") if isinstance(rec, dict) else None
        try:
            t = float(rec["t"])
            if not math.isfinite(t):
                raise ValueError("non-finite time")
            if kind in ("odometry", "landmarks", "scan") and self.safety is not None and self.safety.paused:
                self.paused_records += 1  # fallen or lifted: what it senses now is not where it is
                return None
            if kind == "odometry" and self.leg_odometry is None:
                d = [float(rec[k]) for k in ("dx", "dy", "dtheta")]
                if not all(map(math.isfinite, d)):
                    raise ValueError("non-finite odometry")
                self.loc.odometry(t, *d)
            elif kind == "landmarks" and self.field is not None:
                obs = rec["observations"]
                if not isinstance(obs, list):
                    raise ValueError("observations is not a list")
                self._estimated(t, self.loc.landmarks(t, obs))
                if self.safety is not None:
                    self._safety_event(self.safety.vision(t, self.loc.fit, self.estimate.confidence))
                return obs
            elif kind == "scan" and self.field is None:  # a ScanLocalizer
                self._estimated(t, self.loc.scan(rec))
            elif kind == "joints":
                joints = rec["joints"]
                if self.safety is not None:
                    self._safety_event(self.safety.update(t, joints))
                self.head_angles = (float(joints.get("head_pan", self.head_angles[0])),
                                    float(joints.get("head_tilt", self.head_angles[1])))
                if self.leg_odometry is not None:
                    d = self.leg_odometry.update(joints)
                    if d is not None:
                        self.loc.odometry(t, *d)
            elif kind == "truth":
                self.truth = (float(rec["x"]), float(rec["y"]), float(rec["theta"]))
        except (KeyError, TypeError, ValueError):
            self.bad_records += 1
        return None

    def _safety_event(self, event):
        """Act on a safety state change (onboard.runtime.safety)."""
        if event == "got-up":
            self.loc.spread(0.05, self.safety.cfg.getup_heading_sigma)  # getting up turns the body
        elif event in ("put-down", "lost"):
            self._reset(None)  # put down (or moved) somewhere else: particles over the whole field

    def _reset(self, pose):
        """The localizer reset (None: global localization), and its estimate at once."""
        self.loc.reset(pose)
        self.estimate = self.loc.estimate()

    def _command(self, req):
        """One control-channel request (onboard.runtime.control); raises ValueError (or a LeggedMclError) for a bad one."""
        cmd = req["cmd"]
        if cmd == "status":
            return {"ok": True, "stats": self.stats()}
        if cmd == "set_pose":
            pose = tuple(float(req[k]) for k in ("x", "y", "theta"))
            if not all(map(math.isfinite, pose)):
                raise ValueError("x, y and theta must be finite")
            self._reset(pose)
        elif cmd == "relocalize":
            self._reset(None)
        elif cmd == "set_condition":
            if self.field is None:
                raise ValueError("conditions are the legged filter's")
            self.loc.set_condition(str(req["condition"]))
        elif cmd == "record_start":
            if self.recorder is not None:
                raise ValueError(f"already recording to {self.recorder.path}")
            from onboard.runtime.recorder import Recorder

            try:
                self.recorder = Recorder(str(req["path"]), self.record_header or {"type": "header", "t": 0.0},
                                         max_queue=self.cfg.record_queue)
            except OSError as e:
                raise ValueError(f"{req['path']}: cannot record: {e.strerror}") from None
        elif cmd == "record_stop":
            if self.recorder is None:
                raise ValueError("not recording")
            rec, self.recorder = self.recorder, None
            rec.close(t=self.sensor_t)
            return {"ok": True, "path": str(rec.path), "written": rec.written, "dropped": rec.dropped}
        else:
            raise ValueError(f"unknown command {cmd!r}")
        return {"ok": True}

    def _estimated(self, t, estimate):
        """A sensor update's estimate at sensor time t."""
        self.estimate = estimate
        self.frames += 1
        self.sensor_t = t
        if self.estimates is not None:
            self.estimates.append((t, estimate.x, estimate.y, estimate.theta))

    def _publish(self, now, frame, stats):
        tel, cfg, t = self.telemetry, self.cfg, self.sensor_t
        tel.publish("pose", pose_payload(self.estimate, self.cycles), t)
        if self.truth is not None:  # a simulator's (or a replayed log's) ground truth
            tel.publish("truth", dict(zip(("x", "y", "theta"), self.truth)), t)
        if frame is not None:
            tel.publish("observations", observations_payload(frame, self.field.index), t)
        if now >= self._next_particles:
            self._next_particles = now + 1.0 / cfg.particles_rate
            tel.publish("particles", particles_payload(self.loc.pf.pose, self.loc.pf.p, cfg.particles_count), t)
        if stats is not None:
            tel.publish("stats", stats, t)
        if self.last_frame is not None and now >= self._next_thumbnail:
            self._next_thumbnail = now + 1.0 / cfg.thumbnail_rate
            frame, _, _ = frame_from_record(self.last_frame)
            table = self.camera.vision.table
            small = table.segment(frame[::THUMBNAIL_STEP, ::THUMBNAIL_STEP])  # only the pixels sent
            tel.publish("thumbnail", thumbnail_payload(small, table.classes), t)
        if now >= self._next_static:
            self._next_static = now + cfg.static_every
            tel.publish("static", self.static, t)

    # -- the loop --------------------------------------------------------------------
    def run(self, cycles=None, report=None, report_every=None, before_cycle=None, after_cycle=None):
        """Cycle at the configured rate until stopped, finished, or `cycles` done
        in total; `report(stats)` is called every `report_every` cycles;
        `before_cycle(runtime)` and `after_cycle(runtime)` around each cycle (soak tests)."""
        if self.rate is None:
            self.rate = FixedRate(self.cfg.rate, self.clock, self.sleep)
        gc_was_enabled = gc.isenabled()
        gc.disable()  # collections happen in the slack below, not in the middle of a cycle
        try:
            while not self._stop and not self.backend.finished and (cycles is None or self.cycles < cycles):
                if before_cycle is not None:
                    before_cycle(self)
                self.cycle()
                if after_cycle is not None:
                    after_cycle(self)
                if report is not None and self.cycles % report_every == 0:
                    report(self.stats())
                self._collect_garbage()
                self.rate.wait()
        finally:
            if gc_was_enabled:
                gc.enable()
        return self.stats()

    def _collect_garbage(self):
        slack = self.rate.slack()
        if slack < GC_SLACK:
            return
        t = time.perf_counter()
        gc.collect(2 if self.cycles % GC_FULL_EVERY == 0 and slack > GC_FULL_SLACK else 0)
        self.timings["gc"].append(time.perf_counter() - t)

    def stop(self, *_):
        """Ask the loop to finish the current cycle and return (signal-handler safe)."""
        self._stop = True

    def install_signal_handlers(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self.stop)

    # -- reporting -------------------------------------------------------------------
    def stats(self):
        """A flat map of numbers: timing percentiles (ms), counters, memory (MB)."""
        out = {"cycles": self.cycles, "frames": self.frames, "bad_records": self.bad_records,
               "hal_errors": self.hal_errors}
        if self.leg_odometry is not None:
            out["leg_odometry_unusable"] = self.leg_odometry.unusable
        if self.safety is not None:
            out.update(safety_state=("ok", "fallen", "lifted").index(self.safety.state), paused_records=self.paused_records,
                       **self.safety.counts)
        if self.rate is not None:
            out.update(overruns=self.rate.overruns, late_cycles=self.rate.late_cycles)
        for stage, values in self.timings.items():
            if values:
                v = np.fromiter(values, float) * 1e3
                out[f"{stage}_ms_median"] = round(float(np.median(v)), 4)
                out[f"{stage}_ms_p99"] = round(float(np.percentile(v, 99)), 4)
                out[f"{stage}_ms_max"] = round(float(v.max()), 4)
        out.update(self.loc.counters())
        if self.telemetry is not None:
            out.update(telemetry_sent=self.telemetry.sent, telemetry_dropped=self.telemetry.dropped,
                       telemetry_errors=self.telemetry_errors)
        if self.recorder is not None:
            out.update(recorded=self.recorder.written, record_dropped=self.recorder.dropped)
        out.update(memory_mb=round(resident_mb(), 2), peak_memory_mb=round(peak_resident_mb(), 2))
        for k, v in self.backend.status().items():
            if isinstance(v, (int, float)):
                out[k] = v
        return out


def resident_mb():
    """Current resident memory of this process (MB), from /proc; 0 where unavailable."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


def peak_resident_mb():
    """Peak resident memory of this process (MB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def apply_scheduling(cfg):
    """Real-time priority and CPU affinity as configured; returns the one-line
    warnings for what the system did not permit (the loop runs on regardless)."""
    warnings = []
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, cfg.cpu_affinity)
        except (OSError, AttributeError, ValueError) as e:
            warnings.append(f"cpu_affinity {list(cfg.cpu_affinity)} not applied: {e}")
    if cfg.realtime_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.realtime_priority))
        except PermissionError:
            warnings.append(f"realtime_priority {cfg.realtime_priority} not permitted (needs root or CAP_SYS_NICE); "
                            "running at normal priority")
        except (OSError, AttributeError) as e:
            warnings.append(f"realtime_priority {cfg.realtime_priority} not applied: {e}")
    return warnings
