"""Cost of one filter cycle (odometry motion update + landmark sensor update +
history + reseeding + resampling + estimate) on a fixed, seeded simulated input.

`--cycles N` runs exactly N cycles at one particle count (count instructions
with callgrind as the difference between N and 2N, so start-up cancels);
`--instructions` does that count itself under valgrind."""

import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from hal.scenarios import simulate
from onboard.errors import LeggedMclError
from onboard.field import load_field
from onboard.localizer import Localizer

from tools.common import add_filter_options, filter_config
from tools.sim_calibration import simulated_calibration

HELP = "measure the cost of a filter cycle"
DEFAULT_COUNTS = (100, 400, 1000, 4000)
INPUT_SECONDS = 60.0  # the fixed input: a 60 s figure-8 with kidnaps, cycled over
INPUT_SEED = 12345


def add_arguments(p):
    p.add_argument("--counts", default=",".join(map(str, DEFAULT_COUNTS)), help="particle counts to time")
    p.add_argument("--cycles", type=int, help="run exactly N cycles at --particles (default count) and exit")
    p.add_argument("--repeat", type=int, default=1500, help="cycles timed per particle count")
    p.add_argument("--instructions", action="store_true", help="count x86-64 instructions per cycle with callgrind")
    add_filter_options(p, seed_help="seed of the filter")


def bench_input():
    """Fixed seeded input: a list of (odometry record, landmarks record) pairs."""
    field = load_field()
    cycles, odo = [], None
    for rec in simulate(field, "figure-8", INPUT_SECONDS, seed=INPUT_SEED, disturbance="kidnap", every=15.0):
        if rec["type"] == "odometry":
            odo = rec
        elif rec["type"] == "landmarks" and odo is not None:
            cycles.append((odo, rec))
    return field, cycles


def run_cycles(loc, cycles, n, timer=None):
    """Run n filter cycles over the input (wrapping around); per-cycle seconds if timed."""
    times = np.empty(n) if timer else None
    for k in range(n):
        odo, lm = cycles[k % len(cycles)]
        t0 = timer() if timer else 0.0
        loc.odometry(odo["t"], odo["dx"], odo["dy"], odo["dtheta"])
        loc.landmarks(lm["t"], lm["observations"])
        if timer:
            times[k] = timer() - t0
    return times


def run(args):
    cfg = filter_config(args)
    if args.instructions and args.cycles is None:
        return count_instructions(args, cfg)  # the counted child processes build their own input
    field, cycles = bench_input()
    cal = simulated_calibration(field)
    if args.cycles is not None:
        if args.cycles < 0:
            raise LeggedMclError(f"--cycles must be >= 0, got {args.cycles}")
        run_cycles(Localizer(field, cfg, cal, seed=args.seed), cycles, args.cycles)
        return 0
    try:
        counts = [int(c) for c in args.counts.split(",")]
    except ValueError:
        raise LeggedMclError(f"--counts must be comma-separated integers, got {args.counts!r}") from None
    print(f"filter cycle cost, condition {cfg.condition}, {args.repeat} cycles each "
          f"(input: {INPUT_SECONDS:g} s figure-8 with kidnaps, {len(cycles)} frames)")
    print(f"{'particles':>9} {'median us':>10} {'p99 us':>9} {'mean us':>9}")
    medians = []
    for n in counts:
        loc = Localizer(field, dataclasses.replace(cfg, particles=n), cal, seed=args.seed)
        run_cycles(loc, cycles, 60)  # warm up
        t = run_cycles(loc, cycles, args.repeat, time.perf_counter) * 1e6
        medians.append(np.median(t))
        print(f"{n:>9} {np.median(t):>10.0f} {np.percentile(t, 99):>9.0f} {t.mean():>9.0f}")
    if len(counts) >= 2:
        slope, intercept = np.polyfit(counts, medians, 1)
        print(f"growth: median ~ {intercept:.0f} us + {1000 * slope:.1f} us per 1000 particles (linear fit)")
    return 0


def count_instructions(args, cfg, n=150):
    """Instructions per cycle: callgrind totals of `bench --cycles 2n` minus `--cycles n`, over n."""
    if shutil.which("valgrind") is None:
        raise LeggedMclError("valgrind not found (apt-get install valgrind)")
    totals = []
    for cycles in (n, 2 * n):
        with tempfile.TemporaryDirectory() as tmp:
            cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg.out",
                   sys.executable, "-m", "tools.cli", "bench", "--cycles", str(cycles),
                   "--particles", str(cfg.particles), "--seed", str(args.seed)]
            if args.condition:
                cmd += ["--condition", args.condition]
            if args.config:
                cmd += ["--config", args.config]
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
            res = subprocess.run(cmd, capture_output=True, text=True, env=env)
            m = re.search(r"Collected\s*:\s*(\d+)", res.stderr)
            if res.returncode != 0 or not m:
                raise LeggedMclError(f"callgrind run failed: {res.stderr.strip().splitlines()[-1:]}")
            totals.append(int(m.group(1)))
            print(f"  {cycles} cycles: {totals[-1]:,} instructions", flush=True)
    per_cycle = (totals[1] - totals[0]) / n
    print(f"{per_cycle / 1e6:.2f} M instructions per cycle at {cfg.particles} particles "
          f"(condition {cfg.condition}; budget 2.40 M)")
    return 0
