"""The on-board loop: read the HAL, localize, act, publish, record; at a fixed rate.

One `cycle()`:
  hal        backend.poll(): the records that arrived (odometry, joints, landmarks, frames, scans...)
  vision     (timed inside the driver: camera frames -> observations)
  filter     each record through the driver (onboard.runtime.driver): validation, vision,
             odometry, the safety pause, the localizer; the same code every replay runs
  behaviour  control-channel requests; the task's walk command and the head scanner's pan -> backend
  telemetry  pose (and truth when known) every cycle; particles, stats and static at their rates
  recording  every HAL record into the recorder's queue (never blocks), the estimate after
             each sensor record, control changes, and a `stats` record at the stats rate
`run()` paces cycles with `FixedRate` (absolute deadlines, overruns skipped),
runs the garbage collector in the slack after a cycle instead of inside one
(and, three times a second, gives freed heap pages back to the system: `trim_heap`),
and stops on `stop()`, SIGINT/SIGTERM (see `install_signal_handlers`) or when
a finite backend (a replay) is finished. Nothing a sensor sends can stop it:
a record the filter cannot use is counted (`bad_records`) and skipped; an
exception from the backend is counted (`hal_errors`) and the cycle goes on.
A bug in our own code (any other exception) is caught by the last-resort
handler: counted in `internal_errors`, its traceback written once as an
`error` record in the log and on telemetry, and the loop keeps its rate.
"""

import gc
import math
import os
import resource
import signal
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from onboard.behaviour.behaviour import HeadScanner, make_task
from onboard.logs import records as R
from onboard.runtime.driver import LastResort, estimate_record
from onboard.runtime.fixed_rate import FixedRate
from onboard.runtime.telemetry import (observations_payload, particles_payload, pose_payload, scan_payload,
                                       thumbnail_payload)
from onboard.vision.detector import frame_from_record

SAFETY_MESSAGES = {  # what the console and the `error` topic say when the safety monitor changes state
    "fell": "the robot fell: the filter pauses (odometry and sensors not used) until it is up",
    "lifted": "the robot was picked up: the filter pauses until it is put down",
    "got-up": "the robot is up again: the filter goes on, its particles spread (getting up turns the body)",
    "put-down": "the robot was put down: global localization (it may be anywhere)",
    "lost": "what the robot sees contradicts a confident estimate: global localization",
}
STAGES = ("hal", "vision", "filter", "behaviour", "telemetry", "recording")
NOT_RECORDED_AGAIN = R.OUTPUT_RECORDS + R.RECORDER_RECORDS  # a replayed log's outputs and trailer are not this run's
TIMING_WINDOW = 1024  # cycles of per-stage timings kept for percentiles
GC_SLACK = 0.004  # s: collect the young generation after a cycle only with this much time left
GC_FULL_EVERY = 900  # cycles between full collections (each also needs GC_FULL_SLACK)
GC_FULL_SLACK = 0.015  # s
TRIM_EVERY = 10  # cycles between heap trims (3 a second at 30 Hz; launcher.heap_trimmer), each in a slack of TRIM_SLACK
TRIM_SLACK = 0.004  # s (a trim took 0.26 ms median, 1.1 ms at most, in the soak's process: docs/performance.md)
SCAN_BEAMS_SENT = 90  # a laser scan's beams in `scan` telemetry (evenly strided: a view, not the data)
THUMBNAIL_STEP = 4  # the `thumbnail` telemetry keeps every 4th pixel each way (52 x 40)


class TimingWindow:
    """The latest `size` durations (s) of one stage, in an array allocated once: keeping
    them costs the loop no allocation a cycle (a deque of Python floats held about 300 kB
    across the stages, in the interpreter's arenas)."""

    def __init__(self, size=TIMING_WINDOW):
        self._seconds = np.zeros(size)
        self.count = 0  # durations appended in all

    def append(self, seconds):
        self._seconds[self.count % len(self._seconds)] = seconds
        self.count += 1

    def __len__(self):
        return min(self.count, len(self._seconds))

    @property
    def latest(self):
        """The latest duration (s); 0 before the first."""
        return float(self._seconds[(self.count - 1) % len(self._seconds)]) if self.count else 0.0

    def values(self):
        """The durations kept (s), in no particular order (a copy)."""
        return self._seconds[: len(self)].copy()


@dataclass
class Outputs:
    """What the loop writes to: telemetry (onboard.runtime.telemetry), the recorder,
    the control channel (onboard.runtime.control), the service manager
    (onboard.runtime.service), the recordings' disk budget (onboard.runtime.recordings),
    the `static` telemetry payload, and the header for recordings started over the
    control channel."""

    telemetry: object = None
    recorder: object = None
    control: object = None
    service: object = None
    budget: object = None
    static: dict = field(default_factory=dict)
    record_header: dict | None = None


class Runtime:
    def __init__(self, backend, driver, runtime_cfg, behaviour_cfg, outputs=None, clock=time.monotonic,
                 sleep=time.sleep):
        self.backend, self.driver = backend, driver
        self.cfg = runtime_cfg
        self.out = outputs or Outputs()
        self.clock, self.sleep = clock, sleep
        grid = getattr(driver.loc, "grid", None)  # a laser robot's map: patrol plans its route on it
        self.task = make_task(runtime_cfg.task, driver.field, behaviour_cfg, bounds=driver.loc.bounds, grid=grid,
                              clearance=driver.loc.cfg.clearance if grid is not None else 0.2)
        self.head = HeadScanner(behaviour_cfg)
        self.estimates = None  # set to a list to collect (t, x, y, theta) per sensor record (tests, bench)
        self.cycles = self.hal_errors = self.telemetry_errors = 0
        self.nonfinite_commands = 0  # walk or head commands that were not finite, replaced by standing still
        self.errors = LastResort()  # bugs in the loop's own stages (the driver has its own)
        self._control_records = []  # this cycle's control changes, recorded after its HAL records
        self._closing = []  # recorders stopped over the control channel, finishing in their own threads
        self._last_sensor = None  # loop time of the latest sensor record (None: none yet)
        self.sensor_silent = False  # no camera frame or scan for [runtime] sensor_silence s
        self.silences = 0
        self._record_errors_reported = 0
        self.timings = {s: TimingWindow() for s in STAGES + ("sim", "total", "gc")}
        self._next_snapshot = -math.inf  # sensor time of the next `particles` snapshot in the recording
        self._recorded_t = -math.inf  # the latest time of a record in the recording (the loop's own are stamped so)
        self.rate = None  # the FixedRate of `run`
        self._stop = False
        self.trim_heap = None  # a function giving freed heap pages back (launcher.heap_trimmer), or None
        self._t0 = clock()
        self._next_particles = self._next_stats = self._next_static = self._next_thumbnail = 0.0

    # the driver's state, as the loop's users read it
    loc = property(lambda self: self.driver.loc)
    estimate = property(lambda self: self.driver.estimate)
    truth = property(lambda self: self.driver.truth)
    sensor_t = property(lambda self: self.driver.sensor_t)
    telemetry = property(lambda self: self.out.telemetry)
    recorder = property(lambda self: self.out.recorder)
    control = property(lambda self: self.out.control)
    service = property(lambda self: self.out.service)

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

        fed, step = [], None  # (record, step) in the order fed
        vision_before = self.driver.vision_seconds
        validated = self.backend.validated  # a log's records were checked as they were read
        for rec in records:
            s = self.driver.feed_safely(rec, validated)  # a bug in our code is the driver's last resort's
            fed.append((rec, s, self.driver.last_valid))
            step = s or step
            if s is not None and self.estimates is not None:
                self.estimates.append((s.t, s.estimate.x, s.estimate.y, s.estimate.theta))
        while self.driver.safety_events:  # said as they happen: a fall or a pick-up pauses the filter
            event = self.driver.safety_events.popleft()
            self._announce("safety", SAFETY_MESSAGES.get(event, event))
        marks.append(marks[-1] + self.driver.vision_seconds - vision_before)  # vision ran inside the driver
        marks.append(time.perf_counter())
        self._report_errors("filter", self.driver.errors)

        now = self.loop_time()
        self._watch_sensor(now, step is not None)
        try:
            if self.control is not None:
                self.control.serve(self._command)
            e = self.estimate
            command = self.task.command((e.x, e.y, e.theta))
        except Exception as e:  # a bug in our code: the last resort
            command = (0.0, 0.0, 0.0)  # no trustworthy command: stand
            self.errors.caught(e)
            self._report_errors("behaviour", self.errors)
        pan = self.head.pan(now)
        if not all(math.isfinite(v) for v in (*command, pan)):  # never a NaN command to the motors
            self.nonfinite_commands += 1
            command, pan = (0.0, 0.0, 0.0), 0.0
        self.backend.walk(*command)
        self.backend.head(pan)
        marks.append(time.perf_counter())

        stats = None
        if now >= self._next_stats and (self.telemetry is not None or self.recorder is not None):
            self._next_stats = now + 1.0 / self.cfg.stats_rate
            stats = self.stats()
        if self.telemetry is not None:
            try:
                self._publish(now, step, stats)
            except Exception as e:  # telemetry must never stop the robot: counted, and a bug: reported once
                self.telemetry_errors += 1
                self.errors.caught(e)
                self._report_errors("telemetry", self.errors)
        marks.append(time.perf_counter())

        self._record(fed, stats)
        self._housekeeping(fed)
        marks.append(time.perf_counter())

        # a simulator's poll is its own work (stepping, rendering): kept apart from the robot's cycle
        simulated = marks[1] - marks[0] if self.backend.simulated else 0.0
        for stage, a, b in zip(STAGES, marks, marks[1:]):
            self.timings[stage].append(b - a - (simulated if stage == "hal" else 0.0))
        self.timings["sim"].append(simulated)
        self.timings["total"].append(marks[-1] - t_start - simulated)
        self.cycles += 1

    def _record(self, fed, stats):
        """What the HAL delivered (frames included; a replayed log's own outputs, trailer
        and gaps are not ours), the estimate after each sensor record, this cycle's control changes
        and the loop's stats."""
        controls, self._control_records = self._control_records, []
        if self.recorder is None:
            return
        if self.recorder.errors > self._record_errors_reported:  # once an episode: console and telemetry
            self._record_errors_reported = self.recorder.errors
            self._report_recording(self.recorder)
        for rec, step, valid in fed:
            if not (isinstance(rec, dict) and rec.get("type") in NOT_RECORDED_AGAIN):
                self.recorder.put(rec, validated=valid)  # the driver checked it: the writer need not again
            if step is not None:
                self.recorder.put(estimate_record(step), validated=True)
        # the loop's own records are stamped with the latest time recorded, never before a record before them
        self._recorded_t = max([self._recorded_t, self.sensor_t] + [rec["t"] for rec, _, valid in fed if valid])
        every = self.cfg.particle_snapshots
        if every and any(step is not None for _, step, _ in fed) and self.sensor_t >= self._next_snapshot:
            # after all of this cycle's records: the state a replay takes at this point of the log
            self.recorder.put({"type": R.PARTICLES, "t": self._recorded_t, "state": self.driver.loc.state()},
                              validated=True)
            self._next_snapshot = self.sensor_t + every
        for rec in controls:
            self.recorder.put(rec)
        if stats is not None:  # the loop's own timing, for viewers and plots of the log
            self.recorder.put({"type": R.STATS, "t": self._recorded_t, "stats": stats})

    def _housekeeping(self, fed):
        """The service manager told once the HAL delivered and the filter estimated
        from it (READY); the recordings budget's events said."""
        if self.service is not None and not self.service.ready and any(valid for _, _, valid in fed):
            self.service.send_ready(self._status_line())
        if self.out.budget is not None:
            for line in self.out.budget.take_events():
                self._announce("recording", line)

    def recordings_in_progress(self):
        """The paths being written now (the recordings budget never removes them)."""
        paths = [r.path for r in self._closing if r.alive]
        if self.recorder is not None:
            paths.append(self.recorder.path)
        return paths

    def _status_line(self):
        e = self.estimate
        return (f"cycle {self.cycles}: pose {e.x:+.2f} {e.y:+.2f} m {e.theta:+.2f} rad conf {e.confidence:.2f}; "
                f"overruns {self.rate.overruns if self.rate is not None else 0}; bad records {self.driver.bad_records}")

    def _watch_sensor(self, now, sensed):
        """The sensor's silence: reported once when it starts (console and telemetry) and
        once when it ends; `sensor_silent_s` in every stats."""
        if sensed or self._last_sensor is None:
            if self.sensor_silent:
                print(f"onboard: the sensor is back after {now - self._last_sensor:.1f} s", file=sys.stderr)
            self._last_sensor, self.sensor_silent = now, False
            return
        if not self.sensor_silent and now - self._last_sensor >= self.cfg.sensor_silence:
            self.sensor_silent, self.silences = True, self.silences + 1
            paused = self.driver.safety is not None and self.driver.safety.paused
            self._announce("hal", f"no camera frame or scan for {now - self._last_sensor:.1f} s " +
                           ("(the filter is paused: the robot is fallen or lifted)" if paused else
                            "(the filter runs on odometry)"))

    def _report_recording(self, rec):
        self._announce("recording", f"{rec.error}; {max(rec.on_disk - 1, 0)} records are on disk; until the disk "
                                    "takes writes again the rest are counted as dropped (the loop goes on)")

    def _announce(self, stage, line, traceback_text="", console=None):
        """One line on the console (`console` when it says more) and on the `error` telemetry topic."""
        print(f"onboard: {console or line}", file=sys.stderr)
        if self.telemetry is not None:
            try:
                self.telemetry.publish("error", {"stage": stage, "error": line, "traceback": traceback_text},
                                       self.sensor_t)
            except Exception:
                self.telemetry_errors += 1

    def _report_errors(self, stage, errors):
        """The tracebacks a LastResort has not written out yet, each once: an `error`
        record in the log, the `error` telemetry topic, and stderr."""
        for line, text in errors.take():
            if self.recorder is not None:
                self.recorder.put({"type": R.ERROR, "t": self.sensor_t, "stage": stage, "error": line,
                                   "traceback": text})
            self._announce(stage, line, text, console=f"internal error in {stage} (the loop goes on): {line}")

    def _command(self, req):
        """One control-channel request (onboard.runtime.control); raises ValueError (or a LeggedMclError) for a bad one."""
        cmd = req["cmd"]
        if cmd == "status":
            return {"ok": True, "stats": self.stats()}
        if cmd in R.CONTROL_COMMANDS:  # a change to the filter: applied and recorded as a record
            rec = {k: v for k, v in req.items() if k in ("cmd", "x", "y", "theta", "condition")}
            rec = dict(rec, type=R.CONTROL, t=self.sensor_t)
            self.driver.control(rec)
            self._control_records.append(rec)
        elif cmd == "record_start":
            if self.recorder is not None:
                raise ValueError(f"already recording to {self.recorder.path}")
            from onboard.runtime.recorder import Recorder

            path = os.path.join(self.cfg.recordings, recording_name(req.get("name")))
            if os.path.lexists(path):  # (the writer creates it exclusively too: this is for a clear reply)
                raise ValueError(f"{path}: exists; recordings never replace a file")
            # created, exclusively, by the writer thread: a hung disk must not hang the loop
            self.out.recorder = Recorder(path, self.out.record_header or {"type": "header", "t": 0.0},
                                         max_queue=self.cfg.record_queue, exclusive=True, open_in_thread=True)
            self._record_errors_reported = 0
            return {"ok": True, "path": path}
        elif cmd == "record_stop":
            if self.recorder is None:
                raise ValueError("not recording")
            rec, self.out.recorder = self.recorder, None
            rec.close(t=self.sensor_t, wait=False)  # the trailer and the last sync happen in its thread
            self._closing.append(rec)
            return {"ok": True, "path": str(rec.path), "written": max(rec.written - 1, 0), "dropped": rec.dropped,
                    "error": rec.error}
        else:
            raise ValueError(f"unknown command {cmd!r}")
        return {"ok": True}

    def _publish(self, now, step, stats):
        tel, cfg, t = self.telemetry, self.cfg, self.sensor_t
        tel.serve()  # the peers: connections admitted, subscriptions taken (bounded work)
        pose = pose_payload(self.estimate, self.cycles)
        if self.truth is not None:  # how far off (m): for plotters, which cannot subtract topics
            pose["error"] = math.hypot(pose["x"] - self.truth[0], pose["y"] - self.truth[1])
        tel.publish("pose", pose, t)
        if self.truth is not None:  # a simulator's (or a replayed log's) ground truth
            tel.publish("truth", dict(zip(("x", "y", "theta"), self.truth)), t)
        if step is not None and self.driver.field is not None:
            tel.publish("observations", observations_payload(step.observations, self.driver.field.index), t)
        if step is not None and step.record.get("type") == R.SCAN:
            tel.publish("scan", scan_payload(step.record, SCAN_BEAMS_SENT), t)
        if now >= self._next_particles:
            self._next_particles = now + 1.0 / cfg.particles_rate
            tel.publish("particles", particles_payload(self.loc.pf.pose, self.loc.pf.p, cfg.particles_count), t)
        if stats is not None:
            tel.publish("stats", stats, t)
        if self.driver.last_frame is not None and now >= self._next_thumbnail:
            self._next_thumbnail = now + 1.0 / cfg.thumbnail_rate
            frame, _, _ = frame_from_record(self.driver.last_frame)
            table = self.driver.camera.vision.table
            small = table.segment(frame[::THUMBNAIL_STEP, ::THUMBNAIL_STEP])  # only the pixels sent
            tel.publish("thumbnail", thumbnail_payload(small, table.classes), t)
        if now >= self._next_static:
            self._next_static = now + cfg.static_every
            tel.publish("static", self.out.static, t)

    def loop_time(self):
        """This cycle's time (s): its deadline's since `run` started pacing (so a --fast
        run's behaviour depends on the cycle count alone), else the clock's since creation."""
        if self.rate is not None:
            return self.rate.k * self.rate.period
        return self.clock() - self._t0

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
                if self.service is not None:  # from the loop itself: a hung loop stops pinging
                    self.service.tick(time.monotonic(), self._status_line)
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
        if self.trim_heap is not None and self.cycles % TRIM_EVERY == 0 and slack > TRIM_SLACK:
            self.trim_heap()  # what a fault allocated and freed goes back to the system, not only to malloc
        self.timings["gc"].append(time.perf_counter() - t)

    def close(self):
        """Tell the service manager the loop is stopping, then close the backend and the
        outputs (the recording drained and synced); safe to call twice."""
        if self.service is not None:
            self.service.send_stopping()
        self.backend.close()
        if self.recorder is not None:
            self.recorder.close(t=max(self.sensor_t, self._recorded_t))  # never raises, a full disk or not
        for rec in self._closing:
            rec.join()
        for out in (self.telemetry, self.control, self.out.budget, self.service):
            if out is not None:
                out.close()

    def stop(self, *_):
        """Ask the loop to finish the current cycle and return (signal-handler safe)."""
        self._stop = True

    def install_signal_handlers(self):
        """SIGINT and SIGTERM stop this loop; returns the handlers they replace, for
        `restore_signal_handlers` (a handler left bound to a finished runtime would be
        inherited by every process forked later, which SIGTERM could then not end)."""
        return {sig: signal.signal(sig, self.stop) for sig in (signal.SIGINT, signal.SIGTERM)}

    @staticmethod
    def restore_signal_handlers(previous):
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    # -- reporting -------------------------------------------------------------------
    def stats(self):
        """A flat map of numbers: timing percentiles (ms), counters, memory (MB)."""
        silent = 0.0 if self._last_sensor is None or not self.sensor_silent else self.loop_time() - self._last_sensor
        out = {"cycles": self.cycles, "hal_errors": self.hal_errors, "nonfinite_commands": self.nonfinite_commands,
               "sensor_silent": int(self.sensor_silent), "sensor_silent_s": round(silent, 2), "sensor_silences": self.silences,
               **self.driver.counters()}
        out["internal_errors"] += self.errors.count  # the driver's and the loop's own
        if self.rate is not None:
            out.update(overruns=self.rate.overruns, late_cycles=self.rate.late_cycles)
        for stage, values in self.timings.items():
            if values:
                v = values.values() * 1e3
                median, p99 = percentiles(v, (50, 99))
                out[f"{stage}_ms_median"] = round(median, 4)
                out[f"{stage}_ms_p99"] = round(p99, 4)
                out[f"{stage}_ms_max"] = round(float(v.max()), 4)
        if self.telemetry is not None:
            out.update(self.telemetry.counters(), telemetry_errors=self.telemetry_errors)
        if self.recorder is not None:
            r = self.recorder
            out.update(recorded=max(r.written - 1, 0), recorded_on_disk=max(r.on_disk - 1, 0),
                       record_dropped=r.dropped, record_errors=r.errors, record_suspended=int(r.suspended))
        for part in (self.out.budget, self.service):
            if part is not None:
                out.update(part.counters())
        out.update(memory_mb=round(resident_mb(), 2), peak_memory_mb=round(peak_resident_mb(), 2))
        for k, v in self.backend.status().items():
            if isinstance(v, (int, float)):
                out[k] = v
        return out


def recording_name(name):
    """A control-channel recording's file name: a plain name (no directory, not hidden,
    printable), put under [runtime] recordings; ValueError otherwise."""
    if not isinstance(name, str) or not name or len(name) > 128 or not name.isprintable() or "\x00" in name \
            or os.path.basename(name) != name or name.startswith(".") or "/" in name or "\\" in name:
        raise ValueError(f"record_start: 'name' must be a plain file name (it goes under [runtime] recordings), "
                         f"got {name!r}"[:200])
    return name if name.endswith(".log") else name + ".log"


def resident_mb():
    """Current resident memory of this process (MB), from /proc; 0 where unavailable."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


def percentiles(values, qs):
    """The qs-th percentiles of `values` (linear interpolation, numpy's default), as floats.
    (Not np.percentile or np.median: they import numpy.ma, a megabyte resident.)"""
    s = np.sort(values).tolist()
    out = []
    for q in qs:
        pos = q / 100.0 * (len(s) - 1)
        lo = int(pos)
        hi = min(lo + 1, len(s) - 1)
        out.append(s[lo] + (s[hi] - s[lo]) * (pos - lo))
    return out


def peak_resident_mb():
    """Peak resident memory of this process (MB): /proc's VmHWM, the high-water mark of
    this program's own memory. (getrusage's ru_maxrss survives exec on Linux: a loop
    started by a big parent would report the parent's size.)"""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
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
