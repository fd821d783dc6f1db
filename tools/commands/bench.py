"""Cost of one filter cycle (odometry motion update + landmark sensor update +
history + reseeding + resampling + estimate) on a fixed, seeded simulated input.

`--cycles N` runs exactly N cycles at one particle count, over the fixed input
cycled (`--input FILE`: the input `write_bench_input` wrote, so a counted run
does not simulate it); `--instructions` counts instructions per cycle with
callgrind as the difference between N and 2N cycles, N the input's length, so
start-up cancels and both see the same records.

`--loop` measures the whole on-board cycle instead (`python -m onboard`: HAL
read, vision on rendered camera frames with `--frames-camera`, filter,
behaviour, telemetry, recording) on the simulator and on a replay of what that
run recorded: per-stage median / p99 / max, overruns at 30 Hz and the
process's peak resident memory; with `--instructions`, the instructions per
whole cycle on the replay played twice over (`replay://log?loop=2`).

`--budget` prints every figure of the on-board budget in one table
(tools.commands.bench_budget)."""

import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from hal.sim.scenarios import simulate
from onboard.angles import wrap_one
from onboard.errors import LeggedMclError
from onboard.landmarks.field import load_field
from onboard.landmarks.localizer import Localizer

from tools.commands.bench_inputs import (FILTER_BUDGET, INPUT_SECONDS, INPUT_SEED, LOOP_BUDGET, MEMORY_BUDGET_MB,
                                REAL_VISION_MEDIAN_BUDGET, REAL_VISION_WORST_BUDGET, VISION_BUDGET, VISION_FRAMES,
                                bench_input, count_instructions, count_vision_per_frame, file_input,
                                count_loop_instructions, loop_runs, read_bench_input, run_cycles, vision_input)
from tools.common import add_filter_options, filter_config, shared_data
from tools.importers.poses import relative
from tools.instruction_counts import differenced
from tools.experiments.sim_calibration import simulated_calibration

DEFAULT_COUNTS = (100, 400, 1000, 4000)


def add_arguments(p):
    p.add_argument("--counts", default=",".join(map(str, DEFAULT_COUNTS)), help="particle counts to time")
    p.add_argument("--cycles", type=int, help="run exactly N cycles at --particles (default count) and exit")
    p.add_argument("--input", metavar="FILE", help="--cycles over this input (written by --instructions) instead "
                                                   "of simulating it")
    p.add_argument("--input-seconds", type=float, default=INPUT_SECONDS, help="the fixed input's length, s "
                   f"(default {INPUT_SECONDS:g})")
    p.add_argument("--budget", action="store_true", help="every on-board budget figure in one table: counted "
                   "instructions, wall clock, peak memory, PASS/FAIL")
    p.add_argument("--quick", action="store_true", help="--budget with short inputs (a test of the table, not "
                   "the figures)")
    p.add_argument("--scaling", action="store_true", help="cost per filter cycle at 100..4000 particles and 1, 2, 4, "
                   "8 landmarks seen (with --instructions: counted), with the fixed and per-particle parts fitted")
    p.add_argument("--repeat", type=int, default=1500, help="cycles timed per particle count")
    p.add_argument("--instructions", action="store_true", help="count x86-64 instructions per cycle with callgrind")
    p.add_argument("--loop", action="store_true", help="the whole on-board cycle (python -m onboard) instead of the filter")
    p.add_argument("--loop-cycles", type=int, default=1800, help="cycles per --loop run (default 1800: 60 s at 30 Hz)")
    p.add_argument("--frames-camera", action="store_true", help="--loop with rendered camera frames through vision")
    p.add_argument("--legs", action="store_true", help="drift per metre of odometry from leg joint angles (simulator)")
    p.add_argument("--scan", action="store_true", help="one laser likelihood-field update (with markers) at "
                                                      "10000 particles x 60 beams, and its scaling")
    p.add_argument("--vision", action="store_true", help="vision on one 208x160 frame (fixed rendered input); "
                                                         "with --cycles N exactly N frames, with --instructions counted")
    p.add_argument("--frames", nargs="+", metavar="FRAME", help="--vision on these frames (PNG/PPM YCbCr, raw .yuv) "
                                                                 "instead of rendered ones")
    p.add_argument("--blobs", action="store_true", help="the blob merger's two paths (run by run, vectorized) timed "
                   "on class images of 3-32 blobs: where onboard.vision.blobs.SEQUENTIAL_RUNS should sit")
    p.add_argument("--table", metavar="TABLE", help="--vision with this colour table (a file or a rUNSWift .cal)")
    p.add_argument("--laser-logs", nargs="*", metavar="LOG.gz", help="localization on real CARMEN logs (default: "
                   "the shared ACES and CSAIL logs): a map from the even scans, the odd ones localized from a uniform "
                   "start over --seeds seeds")
    p.add_argument("--landmark-logs", nargs="*", metavar="DATASET_DIR", help="localization on real range-bearing "
                   "landmark logs (UTIAS MRCLAM; default: the shared Dataset 6): every robot from a uniform start with the "
                   "defaults and with the noise calib noise fits on the dataset, over --seeds seeds, beside a plain EKF "
                   "started at the true pose")
    p.add_argument("--markdown", metavar="FILE", help="--landmark-logs: also write the tables as markdown")
    p.add_argument("--force", action="store_true", help="replace --markdown's FILE if it exists")
    p.add_argument("--seeds", type=int, default=10, help="--laser-logs, --landmark-logs: seeds per log (default 10)")
    p.add_argument("--spread", action="store_true", help="--laser-logs: instead of localizing, how sharply each "
                   "fifth odd scan's likelihood picks out its corrected pose (log10 of max/min over a grid around it)")
    p.add_argument("--kld", action="store_true", help="the legged filter with KLD-sampling off and on: particles, "
                                                     "error and time per frame on 120 s figure-8 runs")
    add_filter_options(p, seed_help="seed of the filter")


def run(args):
    if args.spread and args.laser_logs is None:
        raise LeggedMclError("--spread is a --laser-logs option: bench --laser-logs [LOG.gz...] --spread")
    cfg = filter_config(args)
    if args.loop:
        return bench_loop(args, cfg)
    if args.legs:
        return bench_legs(args)
    if args.vision:
        return bench_vision(args)
    if args.blobs:
        return bench_blobs()
    if args.scan:
        return bench_scan(args)
    if args.kld:
        return bench_kld(args, cfg)
    if args.laser_logs is not None:
        return bench_laser_logs(args)
    if args.landmark_logs is not None:
        return bench_landmark_logs(args)
    if args.budget:
        from tools.commands.bench_budget import bench_budget

        return bench_budget(args, cfg)
    if args.scaling:
        from tools.commands.bench_budget import bench_scaling

        return bench_scaling(args, cfg)
    if args.input_seconds <= 0:
        raise LeggedMclError(f"--input-seconds must be > 0, got {args.input_seconds:g}")
    if args.instructions and args.cycles is None:
        per_cycle, _ = count_instructions(cfg, args.seed, args.condition, args.config, args.input_seconds)
        print(f"{per_cycle / 1e6:.2f} M instructions per cycle at {cfg.particles} particles "
              f"(condition {cfg.condition}; budget {FILTER_BUDGET / 1e6:.2f} M)")
        return 0
    if args.cycles is not None:
        if args.cycles < 0:
            raise LeggedMclError(f"--cycles must be >= 0, got {args.cycles}")
        if args.input:
            field, cycles, cal = read_bench_input(args.input)
        else:
            field, cycles = bench_input(args.input_seconds)
            cal = simulated_calibration(field)
        run_cycles(Localizer(field, cfg, cal, seed=args.seed), cycles, args.cycles)
        return 0
    field, cycles = bench_input(args.input_seconds)
    cal = simulated_calibration(field)
    try:
        counts = [int(c) for c in args.counts.split(",")]
    except ValueError:
        raise LeggedMclError(f"--counts must be comma-separated integers, got {args.counts!r}") from None
    print(f"filter cycle cost, condition {cfg.condition}, {args.repeat} cycles each "
          f"(input: {args.input_seconds:g} s of the figure-8 cycled over, {len(cycles)} frames)")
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


def bench_loop(args, cfg):
    if args.loop_cycles < 10:
        raise LeggedMclError(f"--loop-cycles must be >= 10, got {args.loop_cycles}")
    with tempfile.TemporaryDirectory() as tmp:
        sim, replay, log, robot = loop_runs(cfg.particles, args.loop_cycles, tmp, args.frames_camera)
        print(f"whole on-board cycle at {cfg.particles} particles, {args.loop_cycles} cycles "
              f"(python -m onboard --fast; {'rendered camera frames through vision; ' if args.frames_camera else ''}"
              "telemetry to a socket with no subscriber; recording on)")
        print(f"{'stage':>10} | {'sim median':>10} {'p99':>7} {'max':>7} | {'replay median':>13} {'p99':>7} {'max':>7}  (ms)")
        for stage in ("hal", "vision", "filter", "behaviour", "telemetry", "recording", "total", "gc"):
            row = [f"{st.get(f'{stage}_ms_{q}', float('nan')):.3f}" for st in (sim, replay) for q in ("median", "p99", "max")]
            print(f"{stage:>10} | {row[0]:>10} {row[1]:>7} {row[2]:>7} | {row[3]:>13} {row[4]:>7} {row[5]:>7}")
        for name, st in (("sim", sim), ("replay", replay)):
            print(f"{name}: {st['cycles']} cycles, overruns at 30 Hz {st['overruns']}, "
                  f"peak resident memory {st['peak_memory_mb']:.1f} MB (budget {MEMORY_BUDGET_MB:.0f} MB)")
        if args.instructions:
            per_cycle = count_loop_instructions(log, robot, replay["cycles"], tmp)
            print(f"{per_cycle / 1e6:.2f} M instructions per whole cycle (replay, telemetry and recording on; "
                  f"budget {LOOP_BUDGET / 1e6:.1f} M)")
    return 0


def bench_legs(args, seconds=120.0):
    """Dead-reckoning drift of joint-angle odometry on the simulator's trot."""
    from tools.experiments.odometry_drift import COURSE, LEG_SECONDS, dead_reckon

    field = load_field()
    print(f"odometry drift per metre walked: {seconds:g} s of the simulated trot, repeating "
          f"{len(COURSE)} legs of {LEG_SECONDS:g} s (forward, turning, sideways, standing); seed {args.seed}")
    print(f"{'source':>30} | {'vs the legs':>18} | {'vs truth':>18}")
    for contacts in (True, False):
        r = dead_reckon(field, seconds=seconds, seed=args.seed, use_contacts=contacts)
        rows = [("joints", "joints + paw contacts" if contacts else "joints, stance from heights")]
        if contacts:
            rows.append(("walk_engine", "walk engine (commands)"))
        for source, name in rows:
            cells = []
            for ref in ("legs", "truth"):
                pos, head = r.per_metre(source, ref)
                cells.append(f"{100 * pos:5.1f} cm {np.degrees(head):5.2f} deg")
            print(f"{name:>30} | {cells[0]:>18} | {cells[1]:>18}")
        if contacts:
            print(f"{'':>30}   ({r.walked:.1f} m walked; unusable joint samples {r.unusable})")
    return 0


BIAS_FRAMES = 300  # rendered frames for the raw-distance bias report


def vision_bias(field, vision, frames):
    """{(kind, band lo m): median relative raw-distance error} of vision's distances against truth."""
    rows = []
    for frame, pan, (x, y, _) in frames:
        for o in vision.observe(frame, pan, 0.0):
            if o["distance"] is not None:
                lm = field.landmarks[field.index[o["landmark"]]]
                actual = float(np.hypot(lm.x - x, lm.y - y))
                rows.append((lm.kind, int(actual), o["distance"] / actual - 1))
    out = {}
    for kind, band in sorted({(k, b) for k, b, _ in rows}):
        errs = [e for k, b, e in rows if (k, b) == (kind, band)]
        out[(kind, band)] = (float(np.median(errs)), len(errs))
    return out


REACH_FRAMES = 1500  # rendered frames anywhere on the carpet for the detections-by-range report


CAP_FRAMES = 300  # rendered frames with a far beacon for the cap's cost
CLUTTER_PAIRS = (0, 2, 4, 8)


def print_cap_cost(n, seed=INPUT_SEED + 3):
    """What the per-frame cap costs at the far end: `n` frames rendered with a beacon 4-6 m
    away in view, each with k pink-over-yellow pairs (bands of 4-12 px) pasted elsewhere,
    the far beacon's detection rate with the cap (as on board) and without it."""
    import dataclasses

    from hal.sim.render import PALETTE, Renderer
    from onboard.vision.camera import project
    from onboard.vision.config import VisionConfig
    from onboard.vision.detector import default_vision

    field = load_field()
    renderer, rng = Renderer(field), np.random.default_rng(seed)
    modes = {"cap": default_vision(field), "no cap": default_vision(field, cfg=dataclasses.replace(
        VisionConfig(), max_candidates=10 ** 6, max_candidate_pixels=10 ** 9))}
    cam = modes["cap"].cam
    pink, yellow = (np.round(PALETTE[c]).astype(np.uint8) for c in ("pink", "yellow"))
    beacons = [lm for lm in field.landmarks if lm.kind == "beacon" and len(lm.colors) == 2]
    if not beacons:
        return
    x0, x1, y0, y1 = field.carpet
    hits, frames = {}, 0
    while frames < n:
        lm = beacons[rng.integers(len(beacons))]
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if not 4.0 <= np.hypot(lm.x - x, lm.y - y) < 6.0:
            continue
        th = float(np.arctan2(lm.y - y, lm.x - x) + rng.uniform(-0.3, 0.3))
        frame = renderer.frame((x, y, th), 0.0, 0.0, rng)
        bx, by, _ = relative((x, y, th), (lm.x, lm.y, 0.0))  # the beacon in the robot's frame
        u_beacon = float(project(cam, np.array([[bx], [by], [lm.base]]), 0.0, 0.0)[0][0])
        frames += 1
        for k in CLUTTER_PAIRS:
            f, placed = frame.copy(), 0
            while placed < k:
                size = int(rng.integers(4, 12))
                u, v = int(rng.integers(0, cam.width - size)), int(rng.integers(0, cam.height - 2 * size))
                if abs(u - u_beacon) < 20 + size:
                    continue  # not over the beacon
                f[v:v + size, u:u + size], f[v + size:v + 2 * size, u:u + size] = pink, yellow
                placed += 1
            for m, vision in modes.items():
                hits.setdefault((k, m), []).append(any(o["landmark"] == lm.id for o in vision.observe(f, 0.0, 0.0)))
    print(f"the cap's cost at the far end: a beacon 4-6 m away in view, {n} rendered frames, with k beacon-coloured "
          f"pairs pasted elsewhere (detected with the cap / without):")
    for k in CLUTTER_PAIRS:
        print(f"  {k} pairs: {100 * np.mean(hits[k, 'cap']):5.1f} % / {100 * np.mean(hits[k, 'no cap']):5.1f} %")


def print_reach(n, seed=INPUT_SEED + 2):
    """Vision's detection rate by range, the scan grid (as on board) against every pixel
    classified (`scan = "full"`), on `n` frames rendered anywhere on the carpet: the
    landmarks wholly in view, and which of them each found (a detection more than 10 deg
    off its bearing is counted as false), and the frames the per-frame cap reached."""
    import dataclasses

    from hal.sim.render import POLE_HEIGHT, Renderer
    from onboard.vision.camera import project
    from onboard.vision.config import VisionConfig
    from onboard.vision.detector import default_vision

    field = load_field()
    renderer, rng = Renderer(field), np.random.default_rng(seed)
    modes = {"grid": default_vision(field), "full": default_vision(field, cfg=dataclasses.replace(VisionConfig(),
                                                                                                scan="full"))}
    cam = modes["grid"].cam
    x0, x1, y0, y1 = field.carpet
    bands, seen, false = {}, {m: {} for m in modes}, dict.fromkeys(modes, 0)
    for _ in range(n):
        x, y, th = rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)
        pan = float(rng.uniform(-1.3, 1.3))
        frame = renderer.frame((x, y, th), pan, 0.0, rng)
        found = {m: {o["landmark"]: o for o in v.observe(frame, pan, 0.0)} for m, v in modes.items()}
        for lm in field.landmarks:
            bx, by, _ = relative((x, y, th), (lm.x, lm.y, 0.0))  # the landmark in the robot's frame
            d = float(np.hypot(bx, by))
            z0 = (lm.base or POLE_HEIGHT) if lm.kind == "beacon" else 0.0
            side = np.array([-by, bx]) / d * lm.width / 2
            pts = np.array([[bx + k * side[0], by + k * side[1], z] for k in (-1, 1) for z in (z0, z0 + lm.height)]).T
            u, v, depth = project(cam, pts, pan, 0.0)
            whole = bool(np.all(depth > 0) and np.all((u > 0) & (u < cam.width) & (v > 0) & (v < cam.height)))
            band = int(d)
            bands[band] = bands.get(band, 0) + whole
            for m in modes:
                o = found[m].get(lm.id)
                if o is None:
                    continue
                if abs(wrap_one(o["bearing"] - np.arctan2(by, bx))) > np.radians(10):
                    false[m] += 1
                elif whole:
                    seen[m][band] = seen[m].get(band, 0) + 1
    print(f"landmarks wholly in view detected, by range, {n} frames rendered anywhere on the carpet "
          f"(scan grid as on board / every pixel):")
    for band in sorted(bands):
        if bands[band]:
            g, f = (100 * seen[m].get(band, 0) / bands[band] for m in ("grid", "full"))
            print(f"  {band}-{band + 1} m: {g:5.1f} % / {f:5.1f} %  ({bands[band]} in view)")
    st = modes["grid"].stats
    print(f"false detections {false['grid']} / {false['full']}; frames the cap reached {st.capped_frames} "
          f"({st.candidates_skipped} candidates left unlooked at)")


def bench_blobs(sizes=(3, 8, 16, 32), shape=(160, 208)):
    """Median time of `blobs()` through each merge path (the run-by-run union-find and the
    vectorized label propagation) on class images of `sizes` seeded 6x10-pixel blobs of
    three classes: the run count where the vectorized path starts to win. Exits 1 if the two
    paths ever find different blobs."""
    import timeit

    from onboard.vision.blobs import SEQUENTIAL_RUNS, blobs, runs

    rng, differ = np.random.default_rng(0), False
    print(f"blob merger on {shape[1]}x{shape[0]} class images (run by run up to SEQUENTIAL_RUNS = {SEQUENTIAL_RUNS})")
    print(f"{'blobs':>5} {'runs':>5} | {'run by run us':>13} {'vectorized us':>13} | same blobs")
    for n in sizes:
        classes = np.zeros(shape, np.int64)
        for k in range(n):
            r, c = rng.integers(0, shape[0] - 8), rng.integers(0, shape[1] - 12)
            classes[r:r + 6, c:c + 10] = 1 + k % 3
        paths = {"seq": 10 ** 9, "vec": -1}  # sequential_runs: always run by run, never
        us = {k: 1e6 * np.median(timeit.repeat(lambda v=v: blobs(classes, (1, 2, 3), sequential_runs=v),
                                                number=200, repeat=5)) / 200 for k, v in paths.items()}
        same = blobs(classes, (1, 2, 3), sequential_runs=paths["seq"]) == blobs(classes, (1, 2, 3),
                                                                               sequential_runs=paths["vec"])
        print(f"{n:>5} {runs(classes, (1, 2, 3))[0].size:>5} | {us['seq']:>13.1f} {us['vec']:>13.1f} | "
              f"{'yes' if same else 'NO'}")
        differ = differ or not same
    return 1 if differ else 0


def bench_vision(args):
    given = (["--frames", *args.frames] if args.frames else []) + (["--table", args.table] if args.table else [])
    if args.instructions:
        def cmd(cycles):
            return [sys.executable, "-m", "tools.cli", "bench", "--vision", "--cycles", str(cycles), *given]

        per_frame = differenced(cmd, 2 * len(args.frames) if args.frames else 2 * VISION_FRAMES)
        print(f"{per_frame / 1e6:.2f} M instructions per 208x160 frame, the mean (budget {VISION_BUDGET / 1e6:.1f} M "
              f"for a rendered frame; {'frames from files' if args.frames else 'rendered frames'}, "
              f"{'table ' + args.table if args.table else 'the simulator table'})")
        if args.frames:  # each frame alone: the median and the worst are what the budget holds
            counts = count_vision_per_frame(args.frames, args.table)
            for path, n in zip(args.frames, counts):
                print(f"  {n / 1e6:.2f} M  {path}")
            print(f"median {np.median(counts) / 1e6:.2f} M (budget {REAL_VISION_MEDIAN_BUDGET / 1e6:.1f} M for real "
                  f"frames), worst {max(counts) / 1e6:.2f} M (budget {REAL_VISION_WORST_BUDGET / 1e6:.1f} M)")
        return 0
    n = args.cycles if args.cycles is not None else args.repeat
    if n < 0:
        raise LeggedMclError(f"--cycles must be >= 0, got {n}")
    if args.frames:
        field, vision, frames = file_input(args.frames, args.table)
    else:
        field, vision, frames = vision_input()
        if args.table:
            from tools.commands.vision_cmd import load_table

            vision = type(vision)(field, load_table(args.table))
    times = np.empty(n)
    detections = 0
    for k in range(n):
        frame, pan, _ = frames[k % len(frames)]
        t0 = time.perf_counter()
        detections += len(vision.observe(frame, pan, 0.0))
        times[k] = time.perf_counter() - t0
    if args.cycles is None:
        t = times * 1e3
        print(f"vision on a 208x160 frame ({len(frames)} {'frames from files' if args.frames else 'rendered frames'} "
              f"cycled over, {n} timed; {detections / max(n, 1):.2f} detections per frame)")
        print(f"median {np.median(t):.3f} ms, p99 {np.percentile(t, 99):.3f} ms, max {t.max():.3f} ms")
        if args.frames:
            return 0
        bias = vision_bias(*vision_input(BIAS_FRAMES, seed=INPUT_SEED + 1))
        print(f"raw distance (uncorrected) against truth, {BIAS_FRAMES} other rendered frames: median relative error")
        for (kind, band), (err, count) in bias.items():
            print(f"  {kind:>6} {band}-{band + 1} m: {100 * err:+6.1f} %  ({count} detections)")
        print_reach(REACH_FRAMES)
        print_cap_cost(CAP_FRAMES)
    return 0


KLD_SEEDS = (11, 12, 13)
SETTLE_FRAMES = 300  # the first 10 s (global localization) are left out


def bench_kld(args, cfg):
    """The legged filter on 120 s figure-8 runs with KLD-sampling off and on (at its
    configured settings): mean particles, position error and time per frame, after
    the first 10 s of global localization."""
    from onboard.runtime.settings import build_driver, field_from_header, landmark_settings
    from tools.metrics import pose_errors

    field = load_field()
    cal = simulated_calibration(field)
    print(f"legged filter, figure-8 120 s, seeds {', '.join(map(str, KLD_SEEDS))}, after the first 10 s")
    print(f"{'kld':>4} {'mean particles':>15} {'error cm':>9} {'ms per frame update':>20}")
    for enabled in (False, True):
        c = dataclasses.replace(cfg, kld=dataclasses.replace(cfg.kld, enabled=enabled))
        counts, errors, times = [], [], []
        for seed in KLD_SEEDS:
            records = simulate(field, "figure-8", 120.0, seed=seed)
            driver = build_driver(landmark_settings(field_from_header(next(records)), c, cal, seed))
            steps, n, dt = [], [], []
            for rec in records:
                t0 = time.perf_counter()
                step = driver.feed(rec)
                if step is not None:  # a camera frame: its update, and the odometry before it is cheap
                    dt.append(time.perf_counter() - t0)
                    steps.append(step)
                    n.append(driver.loc.pf.n)
            errors.extend(pose_errors(steps)[0][SETTLE_FRAMES:])
            counts.extend(n[SETTLE_FRAMES:])
            times.extend(dt[SETTLE_FRAMES:])
        print(f"{'on' if enabled else 'off':>4} {np.mean(counts):>15.0f} {100 * np.mean(errors):>9.2f} "
              f"{1e3 * np.median(times):>20.3f}")
    return 0


SCAN_BUDGET_MS = 20.0  # one update at 10000 particles x 60 beams


def _median_ms(fn, repeats):
    """Median wall clock of fn() in ms, after one warm-up call."""
    fn()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def _scan_update_ms(grid, kld):
    """Median ms of ScanLocalizer.scan on a simulated drive along the corridor, after
    its first 20 updates, and the particle count then."""
    from hal.sim.corridor_sim import CorridorSimConfig, simulate_corridor
    from onboard.laser.config import ScanFilterConfig
    from onboard.laser.scan_localizer import ScanLocalizer

    cfg = ScanFilterConfig()
    cfg = dataclasses.replace(cfg, kld=dataclasses.replace(cfg.kld, enabled=kld),
                              model=dataclasses.replace(cfg.model, max_range=4.0))
    loc = ScanLocalizer(grid, cfg, seed=INPUT_SEED)
    loc.reset_gaussian((2.0, 1.0, 0.0), 0.2, 0.1)
    times = []
    for rec in simulate_corridor(grid, "corridor", [(2.0, 1.0), (10.0, 1.0)], seed=INPUT_SEED, cfg=CorridorSimConfig()):
        if rec["type"] == "odometry":
            loc.odometry(rec["t"], rec["dx"], rec["dy"], rec["dtheta"])
        elif rec["type"] == "scan":
            before = loc.updates
            t0 = time.perf_counter()
            loc.scan(rec)
            if loc.updates > before:
                times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times[20:])), loc.pf.n


def bench_scan(args):
    """Wall clock of the laser sensor model on the corridor map, particles x beams,
    and of one whole scan update of the localizer at 10000 x 60."""
    from onboard.laser.occupancy_map import load_map
    from onboard.laser.scan_model import ScanModelConfig, scan_log_likelihood, select_beams

    grid = load_map("corridor")
    rng = np.random.default_rng(INPUT_SEED)
    angles = np.radians(np.arange(-135.0, 135.5, 0.5))  # the S300's 541 beams
    ranges = rng.uniform(0.3, 6.0, angles.size)
    reflector = np.zeros(angles.size, bool)
    reflector[100:120] = reflector[400:415] = True  # two markers in view, ~20 beams each: 2 marker beams
    print("laser likelihood field with the marker correction, corridor map (median of 15 updates);")
    print("beams: the evenly spaced ones, plus one per marker seen (2 here)")
    print(f"{'particles':>9} {'beams':>5} {'ms':>8} {'ns per particle-beam':>21}")
    rows = []
    for n, beams in ((1000, 60), (10000, 30), (10000, 60), (10000, 120), (20000, 60)):
        poses = np.stack([rng.uniform(0.5, 11.5, n), rng.uniform(0.3, 1.7, n), rng.uniform(-np.pi, np.pi, n)])
        cfg = ScanModelConfig(max_beams=beams)
        ms = _median_ms(lambda: scan_log_likelihood(poses, select_beams(angles, ranges, reflector, cfg), grid, cfg), 15)
        rows.append((n, beams, ms))
        print(f"{n:>9} {beams:>5} {ms:>8.2f} {1e6 * ms / (n * (beams + 2)):>21.1f}")
    at = next(ms for n, b, ms in rows if (n, b) == (10000, 60))
    print(f"10000 x 60: {at:.2f} ms (budget {SCAN_BUDGET_MS:g} ms)")
    print("one whole scan update (model, weights, resampling, recovery, estimate), tracking in the corridor:")
    for kld in (False, True):
        ms, n = _scan_update_ms(grid, kld)
        print(f"  KLD-sampling {'on ' if kld else 'off'}: {ms:.2f} ms at {n} particles (of at most 10000)")
    seconds, peak_mb = bench_map_load()
    print(f"loading a {MAP_SIDE}x{MAP_SIDE} PNG map with its distance fields (a fresh process, no cache): "
          f"{seconds:.2f} s, peak resident memory {peak_mb:.0f} MB (budget {MAP_LOAD_BUDGET_S:g} s, "
          f"{MAP_LOAD_BUDGET_MB:g} MB)")
    return 0


MAP_SIDE = 2048  # cells: f1tenth's levine.png is this size
MAP_LOAD_BUDGET_S, MAP_LOAD_BUDGET_MB = 3.0, 150.0


def synthetic_map_png(path, side=MAP_SIDE, seed=INPUT_SEED):
    """A side x side building-like PNG map (walls of random rooms, free space inside and
    out to the border), written with Pillow; its YAML beside it."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    img = np.full((side, side), 254, np.uint8)
    for _ in range(400):  # wall segments, 2 cells thick
        x, y = rng.integers(0, side - 200, 2)
        length = int(rng.integers(50, 200))
        if rng.random() < 0.5:
            img[y:y + 2, x:x + length] = 0
        else:
            img[y:y + length, x:x + 2] = 0
    Image.fromarray(img).save(path)
    yaml = os.path.splitext(path)[0] + ".yaml"
    with open(yaml, "w") as f:
        f.write(f"image: {os.path.basename(path)}\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return yaml


def bench_map_load():
    """(seconds, peak MB) of `load_map` on a synthetic 2048x2048 PNG map in a child process."""
    with tempfile.TemporaryDirectory() as tmp:
        yaml = synthetic_map_png(os.path.join(tmp, "big.png"))
        probe = ("import sys, time; from onboard.laser.occupancy_map import load_map; "
                 "from onboard.runtime.loop import peak_resident_mb; t = time.perf_counter(); "
                 "load_map(sys.argv[1], cache=False); print(time.perf_counter() - t); print(peak_resident_mb() * 1024)")
        res = subprocess.run([sys.executable, "-c", probe, yaml], capture_output=True, text=True)
        if res.returncode != 0:
            raise LeggedMclError(f"map load benchmark failed: {res.stderr.strip().splitlines()[-1:]}")
        seconds, peak_kb = res.stdout.split()
    return float(seconds), float(peak_kb) / 1024


def shared_carmen_logs():
    """The shared corrected CARMEN logs (tools.common.shared_data)."""
    folder = shared_data("carmen")
    return sorted(str(p) for p in folder.iterdir() if p.name.endswith((".log", ".log.gz"))) if folder else []


def _scan_config_from(config, header):
    """None, or the log's robot with the [scan] table of `config` (--config; settings to compare),
    keeping what the log says of its scanner (the model's laser_pose and max_range)."""
    if not config:
        return None
    from onboard.runtime.config import load_robot_config
    from onboard.runtime.settings import settings_from_header

    mine = settings_from_header(header).robot
    scan = load_robot_config(config).scan
    model = dataclasses.replace(scan.model, laser_pose=mine.scan.model.laser_pose, max_range=mine.scan.model.max_range)
    return dataclasses.replace(mine, scan=dataclasses.replace(scan, model=model))


def _laser_log_spreads(logs, config):
    """--laser-logs --spread: per log, the 10th-90th percentile over its scans of the likelihood's
    spread (log10 max/min) around the corrected pose, over each box, tempered as configured and
    with every beam counted whole."""
    from onboard.runtime.settings import settings_from_header
    from tools.experiments.laser_logs import SPREAD_BOXES, SPREAD_STEPS, likelihood_spread

    boxes = [f"+-{100 * xy:g} cm, +-{math.degrees(th):.3g} deg" for xy, th in SPREAD_BOXES]
    print(f"real laser logs: the likelihood of every fifth odd scan on a {SPREAD_STEPS}^3 grid of poses around its "
          f"corrected pose, in a map from the even scans: log10(max / min), 10th-90th percentile over the scans")
    for path, header, records, yaml, robot in _odd_scans_in_even_maps(logs, config):
        robot = robot or settings_from_header(header).robot
        for name, s in likelihood_spread(records, yaml, robot).items():
            label = f"{robot.scan.model.effective_beams:g} effective beams" if name == "tempered" else name
            cells = "; ".join(f"over {b}: 10^{np.percentile(s[:, j], 10):.3g} - 10^{np.percentile(s[:, j], 90):.3g}"
                              for j, b in enumerate(boxes))
            print(f"{os.path.basename(path)[:24]:>24} | {label:>20} | {cells}  ({len(s)} scans)", flush=True)
    return 0


def _odd_scans_in_even_maps(logs, config):
    """Per CARMEN log: (path, header, its odd scans' records, the YAML of a map from its even
    scans, the robot of --config or None), made in a temporary folder that goes when done."""
    from tools.experiments.laser_logs import odd_scan_records, prepare

    with tempfile.TemporaryDirectory() as tmp:
        for path in logs:
            log, yaml = prepare(path, tmp)
            header, records = odd_scan_records(log)
            yield path, header, records, yaml, _scan_config_from(config, header)


def bench_laser_logs(args):
    """Per real log and seed: time to first fix, share within 20 cm / 10 deg after it, median and
    max error, jumps over 1 m, time per scan; then from the first corrected pose. `--config ROBOT.toml`
    runs its [scan] settings instead of the defaults."""
    from tools.experiments.laser_logs import localize

    logs = args.laser_logs or shared_carmen_logs()
    if not logs:
        raise LeggedMclError("no CARMEN log given and none found under ../shared/data/carmen")
    if args.seeds < 1:
        raise LeggedMclError(f"--seeds must be >= 1, got {args.seeds}")
    if args.spread:
        return _laser_log_spreads(logs, args.config)
    print("real laser logs: a map from the even scans (map from-log), the odd scans localized in it; "
          "errors against the logs' corrected poses")
    print(f"{'log':>24} {'seed':>4} | {'first fix s':>11} {'within':>7} {'median cm':>9} {'max cm':>7} {'jumps':>5} "
          f"{'ms/scan':>7} {'in 95%':>6}")
    for path, header, records, yaml, robot in _odd_scans_in_even_maps(logs, args.config):
        runs = []
        for seed in range(args.seeds):
            r = localize(header, records, yaml, seed=seed, robot=robot)
            runs.append(r)
            print(f"{os.path.basename(path)[:24]:>24} {seed:>4} | {r.first_fix_s:>11.1f} {100 * r.within:>6.1f}% "
                  f"{r.median_cm:>9.1f} {r.max_cm:>7.0f} {r.jumps:>5} {r.ms_per_scan:>7.1f} {100 * r.covered:>5.1f}%",
                  flush=True)
        t = localize(header, records, yaml, seed=0, start="truth", robot=robot)
        print(f"{'':>24} {'all':>4} | {max(r.first_fix_s for r in runs):>11.1f} "
              f"{100 * min(r.within for r in runs):>6.1f}% {max(r.median_cm for r in runs):>9.1f} "
              f"{max(r.max_cm for r in runs):>7.0f} {sum(r.jumps for r in runs):>5} "
              f"{np.mean([r.ms_per_scan for r in runs]):>7.1f} {100 * min(r.covered for r in runs):>5.1f}%  "
              f"(worst over {args.seeds} seeds; "
              f"{runs[0].scans} scans)")
        print(f"{'':>24} {'true':>4} | from the first corrected pose: within {100 * t.within:.1f}%, median "
              f"{t.median_cm:.1f} cm, max {t.max_cm:.0f} cm, jumps {t.jumps}, in its 95 % ellipsoid "
              f"{100 * t.covered:.1f}%")
    return 0


def shared_mrclam_datasets():
    """The shared MRCLAM dataset folders (tools.common.shared_data)."""
    folder = shared_data("mrclam")
    return sorted(str(p) for p in folder.iterdir() if p.is_dir()) if folder else []


LANDMARK_COLUMNS = ("mean cm", "median", "p95", "within", "first fix s (worst)", "after: mean", "p95", "jumps", "ms/frame")


def bench_landmark_logs(args):
    """Per dataset and robot: the defaults and the dataset's own fitted noise over --seeds seeds
    (and --config's, when given), and the EKF from the true pose; a markdown copy with --markdown."""
    from onboard.runtime.config import load_robot_config
    from tools.experiments.landmark_logs import localize, prepare, reference_ekf, summary

    datasets = args.landmark_logs or shared_mrclam_datasets()
    if not datasets:
        raise LeggedMclError("no MRCLAM dataset given and none found under ../shared/data/mrclam")
    if args.seeds < 1:
        raise LeggedMclError(f"--seeds must be >= 1, got {args.seeds}")
    extra = load_robot_config(args.config) if args.config else None
    lines = ["| dataset, robot | filter | seeds | " + " | ".join(LANDMARK_COLUMNS) + " |",
             "|---|---|---:|" + "---:|" * len(LANDMARK_COLUMNS)]
    print("real landmark logs: each robot from a uniform start, errors against motion-capture truth at every "
          "frame; 'after' from the first fix (20 cm / 10 deg); jumps after it (over 1 m more than the truth moved)")
    with tempfile.TemporaryDirectory() as tmp:
        for folder in datasets:
            logs, noise_path = prepare(folder, tmp)
            calibrated = load_robot_config(noise_path)
            rows = [("defaults", None), ("calib noise", calibrated)] + ([(f"--config {args.config}", extra)]
                                                                       if extra is not None else [])
            for log in logs:
                name = f"{os.path.basename(os.path.normpath(folder))} {log.rsplit('-', 1)[-1][:-4]}"
                results = [(label, args.seeds, summary([localize(log, robot, seed) for seed in range(args.seeds)]))
                           for label, robot in rows]
                results.append(("EKF (true start)", 1, summary([reference_ekf(log, calibrated)])))
                for label, seeds, r in results:
                    cells = [f"{100 * r['mean']:.1f}", f"{100 * r['median']:.1f}", f"{100 * r['p95']:.1f}",
                             f"{100 * r['within']:.0f} %", f"{r['first_fix_s']:.1f}", f"{100 * r['mean_after']:.1f}",
                             f"{100 * r['p95_after']:.1f}", str(r["jumps"]), f"{r['ms_per_frame']:.2f}"]
                    if seeds > 1:
                        cells[0] += f" (worst {100 * r['mean_worst']:.1f})"
                        cells[2] += f" ({100 * r['p95_worst']:.1f})"
                    print(f"{name:>24} {label[:20]:>20} {seeds:>3} | " + "  ".join(f"{h} {c}" for h, c in
                                                                                zip(LANDMARK_COLUMNS, cells)),
                          flush=True)
                    lines.append(f"| {name} | {label} | {seeds} | " + " | ".join(cells) + " |")
    if args.markdown:
        from tools.common import atomic_output

        with atomic_output(args.markdown, force=args.force) as f:
            f.write("\n".join(lines) + "\n")
        print(f"wrote {args.markdown}")
    return 0
