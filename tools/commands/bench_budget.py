"""`legged-mcl bench --budget`: every figure of the on-board budget in one table.

A 576 MHz-class core at 30 Hz has 19.2 M instructions a frame; the whole
on-board cycle, a camera frame through vision included, may take a quarter of
it (the rest is the walk and behaviour's). Rows:
- the filter cycle at 400 particles (condition all), over the fixed 15 s input
  cycled (bench --instructions);
- vision on one rendered 208x160 frame (bench --vision --instructions);
- vision on the real ERS-7 frames beside the project (../shared/data/aibo, with rUNSWift's
  table), each counted alone: the median frame and the worst;
- the whole on-board cycle: `python -m onboard` replaying a recording of the
  simulator with rendered camera frames, through vision, telemetry and
  recording on, the recording played twice over so one whole pass is counted;
- the peak resident memory of that loop on the replay (what a robot runs: no
  simulator), and its largest under the soak's faults (`soak --hal replay://...`
  in real time: the soak's process runs the same loop on the same recording).
Counts are callgrind's, pinned (tools.instruction_counts), differenced over N
and 2N cycles of an input N spans exactly. Wall clock is this host's median.
`--quick` runs short inputs: it tests the table, not the figures.
"""

import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from onboard.errors import LeggedMclError
from tools import instruction_counts as ic

FULL = {"filter_seconds": 15.0, "loop_cycles": 300, "soak_minutes": 1.0}
QUICK = {"filter_seconds": 1.0, "loop_cycles": 30, "soak_minutes": 0.05}


@dataclasses.dataclass
class Row:
    figure: str
    value: float | None  # instructions or MB; None: not counted here
    budget: float
    unit: str  # "M" (instructions) or "MB"
    wall_ms: float | None = None
    note: str = ""

    @property
    def result(self):
        if self.value is None:
            return "UNCOUNTED"
        return "PASS" if self.value <= self.budget else "FAIL"

    def cells(self):
        scale = 1e6 if self.unit == "M" else 1.0
        value = "-" if self.value is None else f"{self.value / scale:.2f} {self.unit}"
        margin = "-" if self.value is None else f"{100 * (1 - self.value / self.budget):+.0f} %"
        wall = "-" if self.wall_ms is None else f"{self.wall_ms:.3f} ms"
        return [self.figure, value, f"{self.budget / scale:.2f} {self.unit}", margin, wall, self.result]


def table(rows):
    """The rows as a Markdown table (what docs/performance.md quotes)."""
    head = ["figure", "counted", "budget", "margin", "wall clock (median)", "result"]
    lines = ["| " + " | ".join(head) + " |", "|---|---:|---:|---:|---:|---|"]
    lines += ["| " + " | ".join(r.cells()) + " |" for r in rows]
    return "\n".join(lines)


def parse_table(text):
    """{figure: {column: cell}} from `table`'s output (for tests and scripts)."""
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    return {cells[0]: dict(zip(head, cells)) for cells in
            ([c.strip() for c in ln.strip("|").split("|")] for ln in lines[1:])}


def filter_row(cfg, seed, sizes, counting):
    from onboard.landmarks.localizer import Localizer
    from tools.commands.bench_inputs import FILTER_BUDGET, bench_input, count_instructions, run_cycles
    from tools.experiments.sim_calibration import simulated_calibration

    cfg = dataclasses.replace(cfg, particles=400)
    field, cycles = bench_input(sizes["filter_seconds"])
    cal = simulated_calibration(field)
    loc = Localizer(field, cfg, cal, seed=seed)
    run_cycles(loc, cycles, len(cycles))  # the first pass: global localization
    wall = 1e3 * float(np.median(run_cycles(loc, cycles, len(cycles), time.perf_counter)))
    value = count_instructions(cfg, seed, seconds=sizes["filter_seconds"], quiet=True, calibration=cal)[0] \
        if counting else None
    return Row(f"filter cycle, 400 particles, condition {cfg.condition}", value, FILTER_BUDGET, "M", wall,
               f"{sizes['filter_seconds']:g} s input ({len(cycles)} cycles) cycled")


def vision_row(counting):
    from tools.commands.bench_inputs import VISION_BUDGET, VISION_FRAMES, vision_input

    _, vision, frames = vision_input()
    times = []
    for frame, pan, _ in frames + frames:
        t0 = time.perf_counter()
        vision.observe(frame, pan, 0.0)
        times.append(time.perf_counter() - t0)
    value = None
    if counting:
        def cmd(n):
            return [sys.executable, "-m", "tools.cli", "bench", "--vision", "--cycles", str(n)]

        value = ic.differenced(cmd, VISION_FRAMES, quiet=True)
    return Row("vision, one 208x160 frame (rendered)", value, VISION_BUDGET, "M", 1e3 * float(np.median(times[len(frames):])),
               f"{VISION_FRAMES} frames")


def real_vision_rows(real, counting):
    """Vision on each real frame (the shared ERS-7 lab frames, rUNSWift's table): the median
    and the worst, each frame counted alone."""
    from tools.commands.bench_inputs import (REAL_VISION_MEDIAN_BUDGET, REAL_VISION_WORST_BUDGET,
                                             count_vision_per_frame, file_input)

    paths, table = real
    _, vision, frames = file_input(paths, table)
    times = {p: [] for p in paths}
    for _ in range(20):
        for p, (frame, _, _) in zip(paths, frames):
            t0 = time.perf_counter()
            vision.observe(frame, 0.0, 0.0)
            times[p].append(time.perf_counter() - t0)
    counts = count_vision_per_frame(paths, table) if counting else None
    wall = [1e3 * float(np.median(times[p])) for p in paths]
    worst = int(np.argmax(counts if counts else wall))
    note = f"{len(paths)} real ERS-7 frames, rUNSWift's {os.path.basename(table)}, each counted alone"
    return [Row("vision, one real cluttered 208x160 frame (median over frames)",
                float(np.median(counts)) if counts else None, REAL_VISION_MEDIAN_BUDGET, "M", float(np.median(wall)),
                note),
            Row("vision, one real cluttered 208x160 frame (worst frame)", counts[worst] if counts else None,
                REAL_VISION_WORST_BUDGET, "M", wall[worst], f"{os.path.basename(paths[worst])}")]


def loop_rows(sizes, counting, tmp, real=None):
    from tools.commands.bench_inputs import (LOOP_BUDGET, MEMORY_BUDGET_MB, count_loop_instructions, loop_runs,
                                             real_frame_log)
    from tools.commands.bench_inputs import _onboard

    sim, replay, log, robot = loop_runs(400, sizes["loop_cycles"], tmp, frames=True)
    value = count_loop_instructions(log, robot, replay["cycles"], tmp, quiet=True) if counting else None
    rows = [Row("whole on-board cycle with a camera frame, 30 Hz, telemetry and recording on", value, LOOP_BUDGET,
                "M", replay.get("total_ms_median"), f"replay of {replay['cycles']} cycles, played twice")]
    if real is not None:  # the same recording, its frames the real ones: vision on clutter in the whole cycle
        real_log = os.path.join(tmp, "real-frames.log")
        real_frame_log(log, real_log, *real)
        st = _onboard(f"replay://{real_log}", None, tmp, "real", ("--config", robot))
        value = count_loop_instructions(real_log, robot, st["cycles"], tmp, quiet=True) if counting else None
        rows.append(Row("whole on-board cycle with a real camera frame, telemetry and recording on", value,
                        LOOP_BUDGET, "M", st.get("total_ms_median"),
                        f"that recording, its frames the real ones in turn ({os.path.basename(real[1])})"))
    rows.append(Row("peak resident memory of that loop (the replay: what a robot runs)", replay["peak_memory_mb"],
                    MEMORY_BUDGET_MB, "MB", None,
                    f"the simulator's process, with its renderer: {sim['peak_memory_mb']:.1f} MB"))
    return log, rows


def soak_row(sizes, tmp, log):
    """The loop's largest resident memory under the soak's faults: `soak` on a replay of
    the recorded frames (replay://LOG?loop=K, so no simulator or renderer in its
    process), in real time (the attacks from outside run on the wall clock): the process's
    high-water mark (VmHWM) when the run ends, before the soak reads the recording back.
    Its process also holds the soak itself: a bound on the loop's own, a close one."""
    from tools.commands.bench_inputs import MEMORY_BUDGET_MB

    out = os.path.join(tmp, "soak.json")
    passes = math.ceil(sizes["soak_minutes"] * 60.0 * 30.0 / sizes["loop_cycles"]) + 1
    cmd = [sys.executable, "-m", "tools.cli", "soak", "--minutes", str(sizes["soak_minutes"]), "--hal",
           f"replay://{log}?loop={passes}", "--record", os.path.join(tmp, "soak.log"), "--force", "--json", out]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise LeggedMclError(f"soak failed: {res.stderr.strip().splitlines()[-1:]}")
    with open(out) as f:
        r = json.load(f)
    return Row("peak resident memory of that loop under the soak's faults", r["peak_memory_mb"],
               MEMORY_BUDGET_MB, "MB", None, f"soak of the replay, {sizes['soak_minutes']:g} min in real time, "
               f"{sum(r['faults'].values())} faults injected, camera frames through vision: the process's "
               f"high-water mark at the end of the run; {r['memory_start_mb']:.1f} MB after the first cycle, "
               f"{r['memory_cycle_max_mb']:.1f} MB at most after any; by fault kind {r['memory_by_fault']}")


def bench_budget(args, cfg):
    sizes = QUICK if args.quick else FULL
    counting = ic.available()
    started = time.perf_counter()
    print("\n".join(ic.host_lines()))
    if not counting:
        print("valgrind not found: instruction counts left out (apt-get install valgrind)")
    from tools.commands.bench_inputs import real_frames

    real = real_frames()
    if real is None:
        print("the real ERS-7 frames (../shared/data/aibo) are not here: their rows left out")
    rows = [filter_row(cfg, args.seed, sizes, counting), vision_row(counting)]
    rows += real_vision_rows(real, counting) if real is not None else []
    with tempfile.TemporaryDirectory() as tmp:
        log, loop = loop_rows(sizes, counting, tmp, real)
        rows += loop
        rows.append(soak_row(sizes, tmp, log))
    print(table(rows))
    for r in rows:
        print(f"  {r.figure}: {r.note}")
    print(f"({'quick: short inputs, a test of the table; ' if args.quick else ''}"
          f"{time.perf_counter() - started:.0f} s)")
    return 1 if any(r.result == "FAIL" for r in rows) else 0


SCALING_PARTICLES = (100, 200, 400, 1000, 4000)
SCALING_LANDMARKS = (1, 2, 4, 8)
SCALING_SECONDS = 3.0  # the input cycled for each count: 90 frames


def bench_scaling(args, cfg):
    """Per filter cycle at each particle count and number of landmarks seen: wall clock
    (this host's mean over three passes of the input, after one: with reseeding every
    second frame the cost is bimodal, and a median of it jumps) and, with
    --instructions, counted instructions; then per landmark count a least-squares line
    instructions = fixed + per-particle x n."""
    from onboard.landmarks.localizer import Localizer
    from tools.commands.bench_inputs import bench_input, count_instructions, run_cycles
    from tools.experiments.sim_calibration import simulated_calibration

    counting = args.instructions and ic.available()
    if counting:
        print("\n".join(ic.host_lines()))
    print(f"filter cycle (condition {cfg.condition}) by particles and landmarks seen per frame; input "
          f"{SCALING_SECONDS:g} s of the figure-8 cycled, every frame seeing exactly k landmarks")
    head = "| particles | " + " | ".join(f"{k} seen" for k in SCALING_LANDMARKS) + " |"
    print(head + "\n" + "|---:" * (len(SCALING_LANDMARKS) + 1) + "|")
    counts, cal = {}, None
    for n in SCALING_PARTICLES:
        c = dataclasses.replace(cfg, particles=n)
        cells = []
        for k in SCALING_LANDMARKS:
            field, cycles = bench_input(SCALING_SECONDS, landmarks_seen=k)
            cal = cal or simulated_calibration(field)  # fitted once: the same for every count
            loc = Localizer(field, c, cal, seed=args.seed)
            run_cycles(loc, cycles, len(cycles))
            wall = 1e3 * float(np.mean(run_cycles(loc, cycles, 3 * len(cycles), time.perf_counter)))
            cell = f"{wall:.3f} ms"
            if counting:
                counts[n, k] = count_instructions(c, args.seed, seconds=SCALING_SECONDS, quiet=True, landmarks_seen=k,
                                                  calibration=cal)[0]
                cell = f"{counts[n, k] / 1e6:.2f} M, " + cell
            cells.append(cell)
        print(f"| {n} | " + " | ".join(cells) + " |", flush=True)
    if counting:
        print("fitted (least squares over the particle counts): instructions per cycle = fixed + per particle x n")
        for k in SCALING_LANDMARKS:
            ns = np.array(SCALING_PARTICLES, float)
            slope, fixed = np.polyfit(ns, [counts[n, k] for n in SCALING_PARTICLES], 1)
            print(f"  {k} seen: {fixed / 1e6:.2f} M fixed + {slope:,.0f} per particle")
    return 0
