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
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from onboard.errors import LeggedMclError, LogError

RECOVERED = 0.20  # m: the estimate is back once within this of the truth (or of its pre-fault error)


def add_arguments(p):
    p.add_argument("--minutes", type=float, default=5.0, help="loop time to run (default 5)")
    p.add_argument("--faults", default="all", help="all, or kind[:per-minute],... (see tools/commands/faults.py)")
    p.add_argument("--serial", action="store_true", help="through the fake controller on a pty (real time)")
    p.add_argument("--fast", action="store_true", help="a virtual clock: as fast as the CPU allows")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", metavar="LOG", help="keep the recording here (default: a temporary file)")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")


class Soak:
    """One soak run: build, run with faults, check the recording."""

    def __init__(self, minutes, rates, serial=False, fast=False, seed=0, record=None):
        from hal.registry import open_backend
        from onboard.landmarks.field import load_field
        from onboard.runtime.launcher import build, parse_launch
        from tools.commands.faults import FaultLog, FaultyBackend, SerialFaults
        from tools.experiments.sim_calibration import simulated_calibration

        self.minutes, self.rates, self.serial, self.fast = minutes, rates, serial, fast
        self.rng = np.random.default_rng(seed)
        self.log = FaultLog()
        self._tmp = None
        if record is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="soak-")
            record = str(Path(self._tmp.name) / "soak.log")
        self.record = record
        self.fake = None
        if serial:
            from tools.commands.fake_controller import FakeController

            self.fake = FakeController(load_field(), seed=seed).start()
            hal = f"serial://{self.fake.device}?baud=1000000"
        else:
            hal = f"sim://?seed={seed}&scenario=figure-8"
        argv = ["--hal", hal, "--task", "figure-8", "--record", record, "--telemetry", "tcp://127.0.0.1:*",
                "--seed", str(seed)] + (["--fast"] if fast else [])
        # the distance correction fitted on a separate simulated run, as the demo does; recorded in the log's header
        launch = dataclasses.replace(parse_launch(argv), calibration=simulated_calibration(load_field()))
        rate = launch.robot.runtime.rate
        self.backend = FaultyBackend(open_backend(hal, field=load_field()), rates, self.rng, self.log, rate)
        self.runtime, self.warnings = build(launch, backend=self.backend)
        self.serial_faults = SerialFaults(self.fake, rates, self.rng, self.log, rate) if self.fake else None
        self.stalled = []  # subscribers that never read
        self.subscriber_p = rates.get("stalled-subscriber", 0.0) / 60.0 / rate
        self.crashes, self.crash_messages = 0, []
        self.errors = []  # (loop time, error m) after each cycle with truth
        self.handed = 0  # records given to the recorder
        self.cycles_target = int(round(minutes * 60.0 * rate))

    def _before(self, rt):
        now = rt.cycles / rt.cfg.rate
        self.backend.tick(now)
        if self.serial_faults is not None:
            self.serial_faults.tick(now)
        if self.subscriber_p and self.rng.random() < self.subscriber_p:
            self._stall_a_subscriber(rt)
            self.log.events.append((now, "stalled-subscriber"))

    def _stall_a_subscriber(self, rt):
        import zmq

        s = zmq.Context.instance().socket(zmq.SUB)
        s.setsockopt(zmq.RCVHWM, 1)
        s.setsockopt(zmq.LINGER, 0)
        s.connect(rt.telemetry.endpoint)
        s.setsockopt(zmq.SUBSCRIBE, b"")
        self.stalled.append(s)  # connected, never read

    def _after(self, rt):
        if rt.truth is not None:
            e = rt.estimate
            self.errors.append((rt.cycles / rt.cfg.rate, math.hypot(e.x - rt.truth[0], e.y - rt.truth[1])))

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
            stats = rt.stats()
            rt.close()
            for s in self.stalled:
                s.close(0)
            if self.serial_faults is not None:
                self.serial_faults.close()
            if self.fake is not None:
                self.fake.stop()
        return self.results(stats)

    def _recovery(self):
        """Worst time (s) until the estimate is back after a fault; and how many never were."""
        if not self.errors:
            return None, 0
        t = np.array([a for a, _ in self.errors])
        err = np.array([b for _, b in self.errors])
        worst, never = 0.0, 0
        for tf, _ in self.log.events:
            k = np.searchsorted(t, tf)
            if k >= len(t):
                continue
            target = max(RECOVERED, err[max(k - 1, 0)])
            back = np.flatnonzero(err[k:] <= target)
            if len(back) == 0:
                never += 1
                worst = max(worst, float(t[-1] - tf))
            else:
                worst = max(worst, float(t[k + back[0]] - tf))
        return worst, never

    def _read_back(self):
        """Records in the log (header and trailer excluded), and the trailer."""
        from onboard.logs.log_format import read_log

        n, trailer, warning = 0, None, None
        try:
            for rec in read_log(self.record):
                if rec["type"] == "recording":
                    trailer = rec
                elif rec["type"] != "header":
                    n += 1
        except LogError as e:
            warning = str(e)
        return n, trailer, warning

    def results(self, stats):
        in_log, trailer, warning = self._read_back()
        dropped = self.runtime.recorder.dropped
        worst, never = self._recovery()
        err = np.array([b for _, b in self.errors]) if self.errors else np.zeros(0)
        return {"minutes": self.minutes, "serial": self.serial, "fast": self.fast, "wall_seconds": round(self.wall, 1),
                "cycles": stats["cycles"], "frames": stats["frames"], "overruns": stats.get("overruns", 0),
                "late_cycles": stats.get("late_cycles", 0), "crashes": self.crashes,
                "crash_messages": self.crash_messages[:5], "faults": self.log.counts(),
                "faults_total": len(self.log.events), "worst_recovery_s": worst, "not_recovered": never,
                "bad_records": stats["bad_records"], "hal_errors": stats["hal_errors"],
                "internal_errors": stats["internal_errors"], "internal_error": self.runtime.errors.last or self.runtime.driver.errors.last,
                "rejected_observations": stats.get("rejected_observations", 0),
                "unusable_distances": stats.get("unusable_distances", 0),
                "telemetry_sent": stats.get("telemetry_sent", 0),
                "telemetry_dropped": stats.get("telemetry_dropped", 0),
                "records_handed": self.handed, "records_in_log": in_log, "records_dropped_counted": dropped,
                "records_lost": self.handed - in_log - dropped, "log_warning": warning,
                "trailer": trailer, "mean_error_m": float(err.mean()) if len(err) else None,
                "total_ms_p99": stats.get("total_ms_p99"), "peak_memory_mb": stats.get("peak_memory_mb"),
                **({"serial_" + k[len("serial_"):]: v for k, v in stats.items() if k.startswith("serial_")})}


def table(r):
    lines = ["| fault | injected |", "|---|---:|"]
    lines += [f"| {k} | {v} |" for k, v in sorted(r["faults"].items())]
    lines += ["", "| measure | value |", "|---|---:|"]
    rows = [("loop time", f"{r['minutes']:g} min ({'virtual clock' if r['fast'] else 'real time'}, "
                          f"{r['wall_seconds']:g} s wall)"),
            ("path", "fake serial controller" if r["serial"] else "simulator backend"),
            ("cycles run", r["cycles"]), ("overruns", r["overruns"]), ("crashes", r["crashes"]),
            ("worst recovery after a fault", "-" if r["worst_recovery_s"] is None else f"{r['worst_recovery_s']:.1f} s"),
            ("faults not recovered from by the end", r["not_recovered"]),
            ("bad records counted", r["bad_records"]), ("HAL exceptions counted", r["hal_errors"]),
            ("internal errors caught (bugs)", r["internal_errors"]),
            ("observations rejected", r["rejected_observations"]),
            ("distances unusable (kept as bearings)", r["unusable_distances"]), ("telemetry messages dropped", r["telemetry_dropped"]),
            ("records to the recorder", r["records_handed"]), ("records in the log", r["records_in_log"]),
            ("records dropped (counted)", r["records_dropped_counted"]), ("records lost", r["records_lost"]),
            ("cycle time p99", f"{r['total_ms_p99']:.2f} ms" if r["total_ms_p99"] is not None else "-"),
            ("peak memory", f"{r['peak_memory_mb']:.1f} MB" if r["peak_memory_mb"] else "-")]
    if r["serial"]:
        rows += [(k, v) for k, v in r.items() if k.startswith("serial_") and isinstance(v, (int, float))]
    lines += [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines)


def run(args):
    from tools.commands.faults import parse_spec

    if not args.minutes > 0:
        raise LeggedMclError(f"--minutes must be > 0, got {args.minutes}")
    try:
        rates = parse_spec(args.faults, serial=args.serial)
    except ValueError as e:
        raise LeggedMclError(f"--faults: {e}") from None
    if args.serial and args.fast:
        raise LeggedMclError("--serial runs in real time (the fake controller keeps the wall clock); drop --fast")
    soak = Soak(args.minutes, rates, args.serial, args.fast, args.seed, args.record)
    for w in soak.warnings:
        print(f"warning: {w}", file=sys.stderr)
    r = soak.run()
    print(table(r))
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1, default=str))
    if r["crashes"] or r["records_lost"]:
        print(f"FAIL: {r['crashes']} crash(es), {r['records_lost']} record(s) lost", file=sys.stderr)
        return 1
    return 0
