"""`legged-mcl soak --minutes M --faults SPEC`: the on-board runtime on the
simulator (or through the fake serial controller, `--serial`) while faults are
injected (tools.commands.faults), recording and publishing telemetry as on the robot.

It ends with a table: faults injected by kind, cycles run, overruns, crashes
(an exception out of a cycle: counted, and the loop restarted), the worst
recovery time of the estimate after a fault (until it is back within 20 cm of
the truth, or within what it was before the fault), and records lost from the
recording (records the loop handed the recorder and the log does not hold,
less those counted as dropped; must be 0). `--fast` runs on a virtual clock
(as fast as the CPU allows); without it the loop holds its real 30 Hz. The
distance correction is fitted on a separate simulated run, as the demo's is.
"""

import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from onboard.errors import LeggedMclError

RECOVERED = 0.20  # m: the estimate is back once within this of the truth (or of its pre-fault error)


def add_arguments(p):
    p.add_argument("--minutes", type=float, default=5.0, help="loop time to run (default 5)")
    p.add_argument("--faults", default="all", help="all, or kind[:per-minute],... (see tools/commands/faults.py)")
    p.add_argument("--serial", action="store_true", help="through the fake controller on a pty (real time)")
    p.add_argument("--fast", action="store_true", help="a virtual clock: as fast as the CPU allows")
    p.add_argument("--frames", action="store_true", help="the simulator renders camera frames for the loop's vision "
                                                          "(default: landmark observations)")
    p.add_argument("--hal", metavar="URL", help="the backend to soak (default: the simulator); e.g. "
                   "replay://LOG?loop=5, a robot's recording with frames: no simulator or renderer in the process, "
                   "so its memory is the loop's")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", metavar="LOG", help="keep the recording here (default: a temporary file)")
    p.add_argument("--force", action="store_true", help="let --record replace an existing file")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")


ATTRIBUTION_SECONDS = 3.0  # an overrun within this long after a fault (or while it lasts) is that fault's
PROGRESS_SECONDS = 10.0  # wall time between progress lines


class Soak:
    """One soak run: build, run with faults, check the recording."""

    def __init__(self, minutes, rates, serial=False, fast=False, seed=0, record=None, progress=None, frames=False,
                 hal=None):
        import socket

        from hal.combined import CombinedBackend
        from hal.devices.zmq_camera_backend import ZmqCameraBackend
        from hal.registry import open_backend
        from onboard.landmarks.field import load_field
        from onboard.runtime.launcher import build, parse_launch
        from tools.commands.faults import CAMERA_FAULTS, ExternalFaults, FaultLog, FaultyBackend, SerialFaults

        self.minutes, self.rates, self.serial, self.fast = minutes, rates, serial, fast
        self.progress = progress  # a file to print a progress line to every PROGRESS_SECONDS, or None
        self.rng = np.random.default_rng(seed)
        self.log = FaultLog()
        self._tmp = tempfile.TemporaryDirectory(prefix="soak-")  # the recording unless given; the serial link
        if record is None:
            record = str(Path(self._tmp.name) / "soak.log")
        self.record = record
        self.fake = None
        if serial:
            from tools.commands.fake_controller import FakeController

            # the port by a stable name, as udev names a USB adapter (/dev/serial/by-id/...): a cable
            # plugged back in is a new pty, under another /dev/pts number when one was taken meanwhile
            self.fake = FakeController(load_field(), seed=seed, link=str(Path(self._tmp.name) / "controller")).start()
            hal = f"serial://{self.fake.device}?baud=1000000"
        elif hal is None:
            hal = f"sim://?seed={seed}&scenario=figure-8" + ("&camera=frames" if frames else "")
        argv = ["--hal", hal, "--task", "figure-8", "--record", record, "--force", "--telemetry", "tcp://127.0.0.1:*",
                "--seed", str(seed)] + (["--fast"] if fast else [])
        launch = parse_launch(argv)
        if not hal.startswith("replay://"):  # a replay takes the recording's settings, its calibration among them
            # the distance correction fitted on a separate simulated run, as the demo does; recorded in the log's header
            # (imported here: a replay's soak measures the loop's memory, and the fit brings the simulator in)
            from tools.experiments.sim_calibration import simulated_calibration

            launch = dataclasses.replace(launch, calibration=simulated_calibration(load_field()))
        rate = launch.robot.runtime.rate
        self.faulty = FaultyBackend(open_backend(hal, field=load_field()), rates, self.rng, self.log, rate)
        backend, camera_endpoint = self.faulty, None
        if any(rates.get(k) for k in CAMERA_FAULTS):  # a zmq:// camera beside, for its publisher to attack
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                camera_endpoint = f"tcp://127.0.0.1:{s.getsockname()[1]}"
            backend = CombinedBackend(self.faulty, ZmqCameraBackend(camera_endpoint))
        self.runtime, self.warnings = build(launch, backend=backend)
        self.serial_faults = SerialFaults(self.fake, rates, self.rng, self.log, rate) if self.fake else None
        self.external = ExternalFaults(rates, self.rng, self.log, rate, camera_endpoint)
        self.crashes, self.crash_messages = 0, []
        self.cycles_target = int(round(minutes * 60.0 * rate))
        # per cycle, preallocated (the soak's own bookkeeping must not look like the loop's memory):
        # loop time, position error (m; NaN without truth), resident memory (MB)
        self.trace = np.full((self.cycles_target + 1, 3), np.nan)
        self._traced = 0
        self.overruns = []  # (loop time, deadlines missed, the cycle's slowest stage)
        self.handed = 0  # records given to the recorder
        self._overruns_seen = 0
        self._next_progress = time.perf_counter() + PROGRESS_SECONDS

    def _before(self, rt):
        now = rt.cycles / rt.cfg.rate
        self.faulty.tick(now)
        if self.serial_faults is not None:
            self.serial_faults.tick(now)
        self.external.tick(now, rt)

    def _after(self, rt):
        from onboard.runtime.loop import resident_mb

        now = rt.cycles / rt.cfg.rate
        if self._traced < len(self.trace):
            e, truth = rt.estimate, rt.truth
            err = math.hypot(e.x - truth[0], e.y - truth[1]) if truth is not None else math.nan
            self.trace[self._traced] = (now, err, resident_mb())
            self._traced += 1
        if rt.rate is not None and rt.rate.overruns > self._overruns_seen:
            from onboard.runtime.loop import STAGES

            stage = max(STAGES + ("gc",), key=lambda s: rt.timings[s].latest)
            self.overruns.append((now, rt.rate.overruns - self._overruns_seen, stage))
            self._overruns_seen = rt.rate.overruns
        if self.progress is not None and time.perf_counter() >= self._next_progress:
            self._next_progress += PROGRESS_SECONDS
            st = rt.stats()
            print(f"soak: {now / 60:.1f} of {self.minutes:g} min loop time, {rt.cycles} cycles, "
                  f"{len(self.log.events)} faults, {self.crashes} crashes, {st.get('overruns', 0)} overruns, "
                  f"{st['memory_mb']:.1f} MB", file=self.progress, flush=True)

    def run(self):
        rt = self.runtime
        original_put = rt.recorder.put

        def counting_put(rec, validated=False):
            self.handed += 1
            return original_put(rec, validated)

        rt.recorder.put = counting_put
        start = time.perf_counter()
        try:
            while rt.cycles < self.cycles_target:
                try:
                    rt.run(self.cycles_target, before_cycle=self._before, after_cycle=self._after)
                except Exception as e:  # a bug: counted, reported, and the loop goes on
                    self.crashes += 1
                    self.crash_messages.append(f"{type(e).__name__}: {e}")
                    rt.cycles += 1
        finally:
            self.wall = time.perf_counter() - start
            self.external.close()
            stats = rt.stats()
            rt.close()
            if self.serial_faults is not None:
                self.serial_faults.close()
            if self.fake is not None:
                self.fake.stop()
        return self.results(stats)

    def _recovery(self):
        """Per fault kind: the worst time (s) until the estimate was back after one, and
        how many it never came back from by the end."""
        out = {}
        t, err = self._errors()
        if not len(t):
            return out
        for tf, kind in self.log.events:
            k = np.searchsorted(t, tf)
            if k >= len(t):
                continue
            worst, never = out.get(kind, (0.0, 0))
            target = max(RECOVERED, err[max(k - 1, 0)])
            back = np.flatnonzero(err[k:] <= target)
            if len(back) == 0:
                out[kind] = (max(worst, float(t[-1] - tf)), never + 1)
            else:
                out[kind] = (max(worst, float(t[k + back[0]] - tf)), never)
        return out

    def _errors(self):
        """(loop times, position errors) of the cycles with truth."""
        trace = self.trace[: self._traced]
        known = np.isfinite(trace[:, 1])
        return trace[known, 0], trace[known, 1]

    def _near(self, t):
        """The fault kinds fired in the ATTRIBUTION_SECONDS before loop time t, or ["no fault"]."""
        return sorted({k for tf, k in self.log.events if t - ATTRIBUTION_SECONDS <= tf <= t}) or ["no fault"]

    def _attributed_overruns(self):
        """Deadlines missed, by the fault kinds fired in the ATTRIBUTION_SECONDS before
        (or "no fault"), and by the cycle's slowest stage."""
        by_fault, by_stage = {}, {}
        for t, missed, stage in self.overruns:
            for kind in self._near(t):
                by_fault[kind] = by_fault.get(kind, 0) + missed
            by_stage[stage] = by_stage.get(stage, 0) + missed
        return by_fault, by_stage

    def _attributed_memory(self):
        """The peak resident memory (MB) after each cycle, by the fault kinds fired in the
        ATTRIBUTION_SECONDS before (or "no fault"): which fault costs memory, and what the
        loop takes when none just struck."""
        t, mb = self.trace[: self._traced, 0], self.trace[: self._traced, 2]
        out, any_near = {}, np.zeros(len(t), bool)
        for kind in sorted({k for _, k in self.log.events}):
            fired = np.array([tf for tf, k in self.log.events if k == kind])  # in time order
            i = np.searchsorted(fired, t, side="right")
            near = (i > 0) & (t - fired[np.maximum(i - 1, 0)] <= ATTRIBUTION_SECONDS)
            any_near |= near
            if near.any():
                out[kind] = round(float(mb[near].max()), 1)
        if (~any_near).any():
            out["no fault"] = round(float(mb[~any_near].max()), 1)
        return out

    def _read_back(self):
        """Records in the log the loop handed in (header, trailer and gap records excluded), and the trailer."""
        from onboard.logs.log_format import LogReader

        n, trailer, gaps = 0, None, 0
        reader = LogReader(self.record)
        for rec in reader:
            if rec["type"] == "recording":
                trailer = rec
            elif rec["type"] == "gap":
                gaps += 1
            else:
                n += 1
        return n, trailer, reader.damage, gaps

    def results(self, stats):
        in_log, trailer, warning, gaps = self._read_back()
        dropped = self.runtime.recorder.dropped
        recovery = self._recovery()
        worst = max((w for w, _ in recovery.values()), default=None)
        never = sum(n for _, n in recovery.values())
        by_fault, by_stage = self._attributed_overruns()
        memory = self._attributed_memory()
        _, err = self._errors()
        return {"minutes": self.minutes, "serial": self.serial, "fast": self.fast, "wall_seconds": round(self.wall, 1),
                "cycles": stats["cycles"], "frames": stats["frames"], "overruns": stats.get("overruns", 0),
                "late_cycles": stats.get("late_cycles", 0), "crashes": self.crashes,
                "crash_messages": self.crash_messages[:5], "faults": self.log.counts(),
                "faults_total": len(self.log.events), "worst_recovery_s": worst, "not_recovered": never,
                "recovery_by_fault": {k: {"worst_s": round(w, 2), "not_recovered": n} for k, (w, n) in recovery.items()},
                "overruns_by_fault": by_fault, "overruns_by_stage": by_stage, "memory_by_fault": memory,
                "bad_records": stats["bad_records"], "hal_errors": stats["hal_errors"],
                "internal_errors": stats["internal_errors"], "internal_error": self.runtime.errors.last or self.runtime.driver.errors.last,
                "rejected_observations": stats.get("rejected_observations", 0),
                "unusable_distances": stats.get("unusable_distances", 0),
                "nonfinite_resets": stats.get("nonfinite_resets", 0),
                **{k: v for k, v in stats.items() if k.startswith(("telemetry_", "camera_", "serial_", "record_", "joint_"))},
                "records_handed": self.handed, "records_in_log": in_log, "records_dropped_counted": dropped,
                "records_lost": self.handed - in_log - dropped, "recording_gaps": gaps, "log_warning": warning,
                "trailer": trailer, "mean_error_m": float(err.mean()) if len(err) else None,
                "total_ms_p99": stats.get("total_ms_p99"), "peak_memory_mb": stats.get("peak_memory_mb"),
                "memory_start_mb": float(self.trace[0, 2]) if self._traced else None,  # after the first cycle
                "memory_cycle_max_mb": float(np.nanmax(self.trace[: self._traced, 2])) if self._traced else None}


def table(r):
    lines = [f"| fault | injected | worst recovery | not recovered | overruns within {ATTRIBUTION_SECONDS:g} s | "
             f"peak memory within {ATTRIBUTION_SECONDS:g} s |", "|---|---:|---:|---:|---:|---:|"]
    rec, over, mem = r["recovery_by_fault"], r["overruns_by_fault"], r["memory_by_fault"]
    for k, v in sorted(r["faults"].items()):
        w = rec.get(k, {})
        lines.append(f"| {k} | {v} | {w['worst_s']:.1f} s |" if "worst_s" in w else f"| {k} | {v} | - |")
        lines[-1] += f" {w.get('not_recovered', 0)} | {over.get(k, 0)} | {mem.get(k, '-')} MB |"
    lines.append(f"| (no fault in the {ATTRIBUTION_SECONDS:g} s before) | | | | {over.get('no fault', 0)} | "
                 f"{mem.get('no fault', '-')} MB |")
    lines += ["", "| measure | value |", "|---|---:|"]
    stages = ", ".join(f"{k} {v}" for k, v in sorted(r["overruns_by_stage"].items())) or "-"
    rows = [("loop time", f"{r['minutes']:g} min ({'virtual clock' if r['fast'] else 'real time'}, "
                          f"{r['wall_seconds']:g} s wall)"),
            ("path", "fake serial controller" if r["serial"] else "simulator backend"),
            ("cycles run", r["cycles"]), ("overruns (deadlines missed)", r["overruns"]),
            ("overruns by the cycle's slowest stage", stages), ("crashes", r["crashes"]),
            ("worst recovery after a fault", "-" if r["worst_recovery_s"] is None else f"{r['worst_recovery_s']:.1f} s"),
            ("faults not recovered from by the end", r["not_recovered"]),
            ("bad records counted", r["bad_records"]), ("HAL exceptions counted", r["hal_errors"]),
            ("internal errors caught (bugs)", r["internal_errors"]),
            ("non-finite particle sets reset", r["nonfinite_resets"]),
            ("observations rejected", r["rejected_observations"]),
            ("distances unusable (kept as bearings)", r["unusable_distances"]),
            ("records to the recorder", r["records_handed"]), ("records in the log", r["records_in_log"]),
            ("records dropped (counted)", r["records_dropped_counted"]), ("records lost", r["records_lost"]),
            ("recording gaps (resumed after a full disk)", r["recording_gaps"]),
            ("cycle time p99", f"{r['total_ms_p99']:.2f} ms" if r["total_ms_p99"] is not None else "-"),
            ("peak memory of the soak process (loop, simulator or fake controller, bookkeeping)",
             f"{r['peak_memory_mb']:.1f} MB" if r["peak_memory_mb"] else "-")]
    rows += [(k, v) for k, v in sorted(r.items()) if k.startswith(("telemetry_", "camera_", "serial_", "record_", "joint_"))
             and isinstance(v, (int, float)) and not isinstance(v, bool)]
    lines += [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines)


def run(args):
    from tools.commands.faults import SERIAL_FAULTS, parse_spec

    if not (args.minutes > 0 and math.isfinite(args.minutes)):
        raise LeggedMclError(f"--minutes must be > 0, got {args.minutes}")
    try:
        rates = parse_spec(args.faults, serial=args.serial)
    except ValueError as e:
        raise LeggedMclError(f"--faults: {e}") from None
    if args.serial and args.fast:
        raise LeggedMclError("--serial runs in real time (the fake controller keeps the wall clock); drop --fast")
    if args.faults.strip() == "all" and not args.serial:
        print(f"note: --faults all without --serial leaves out the serial-link faults ({', '.join(SERIAL_FAULTS)}); "
              "add --serial to include them", file=sys.stderr)
    if args.record and not args.force and os.path.lexists(args.record):  # before the run, not after it
        raise LeggedMclError(f"{args.record}: exists; give --force to record over it")
    if args.frames and args.serial:
        raise LeggedMclError("--frames: the fake controller has no camera; drop --serial")
    if args.hal and (args.serial or args.frames):
        raise LeggedMclError("--hal names the backend itself: drop --serial and --frames")
    soak = Soak(args.minutes, rates, args.serial, args.fast, args.seed, args.record, progress=sys.stderr,
                frames=args.frames, hal=args.hal)
    for w in soak.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"soak: {args.minutes:g} min of loop time, faults: {', '.join(sorted(rates))}", file=sys.stderr, flush=True)
    r = soak.run()
    print(table(r))
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1, default=str))
    if r["crashes"] or r["records_lost"]:
        print(f"FAIL: {r['crashes']} crash(es), {r['records_lost']} record(s) lost", file=sys.stderr)
        return 1
    return 0
