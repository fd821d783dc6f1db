"""Reproduce the papers' experiments on the simulators and write a report with
the published figures beside ours.

The legged-robot paper, NAME: accuracy (Tables I-II), stability (III), keeper
(IV), recovery (V-VI), or all. The paper's six conditions run with the
paper's reseeding (two or three landmarks needed); the row `ours` is
condition all with legged-mcl's defaults (single-landmark reseeding too).

The reflective-marker paper, in the corridor: markers-gaussian (case 1),
markers-clusters (case 2), markers-kidnap (case 3), or markers (all three);
see tools/experiments/marker_experiments.py."""

import dataclasses
import json
import os
import signal
import sys
import time
from multiprocessing import get_all_start_methods, get_context
from pathlib import Path

from hal.sim.simulator import load_sim_config
from onboard.behaviour.behaviour import BehaviourConfig
from onboard.landmarks.config import CONDITIONS
from onboard.runtime.config import load_config
from onboard.errors import LeggedMclError
from onboard.landmarks.field import load_field

from tools.experiments import paper as ex
from tools.experiments import marker_experiments as mx
from tools.experiments.sim_calibration import simulated_calibration

LEGGED_NAMES = ("accuracy", "stability", "keeper", "recovery", "all")
MARKER_NAMES = ("markers-gaussian", "markers-clusters", "markers-kidnap", "markers")
NAMES = LEGGED_NAMES + MARKER_NAMES
OURS = "ours"
RECOVERY_CONDITIONS = ("none", "hst", "dst+fa", "all", OURS)  # the paper's Table V rows, plus ours
DISTURBANCES = ("undisturbed", "collision", "kidnap")
PAPER_RESEED_FRACTION = 0.05  # "a few of the particles with low probability are replaced", every frame


def add_arguments(p):
    p.add_argument("name", choices=NAMES, metavar="NAME", help=", ".join(NAMES))
    p.add_argument("--runs", type=int, help="runs per condition (default 10; --quick 2)")
    p.add_argument("--seed", type=int, default=0, help="first seed; run k uses seed + k")
    p.add_argument("--minutes", type=float, help="recovery: simulated minutes per condition and disturbance "
                                                 "(default 120 as in the paper; --quick 2)")
    p.add_argument("--quick", action="store_true", help="a small version (under a minute)")
    p.add_argument("--out", metavar="DIR", default="experiment-results", help="report directory")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes")
    p.add_argument("--config", metavar="CFG", help="robot config TOML (default: built-in defaults)")
    p.add_argument("--sim-config", metavar="TOML", help="simulator noise settings ([sim] table)")
    p.add_argument("--map", metavar="YAML", help="markers: the corridor map (default: the shipped corridor)")
    p.add_argument("--particles", type=int, help="markers: particles (default 10000 as in the paper; --quick 2000)")
    p.add_argument("--max-range", type=float, default=4.0,
                   help="markers: the scanner's usable range, m (default 4: the corridor's ends out of range "
                        "from its middle)")


def make_setups(args):
    field = load_field()
    sim_cfg = load_sim_config(args.sim_config)
    cfg = load_config(args.config)
    cal = simulated_calibration(field, sim_cfg)
    # the paper's reseeding: two or three landmarks needed, distances only once corrected (FA),
    # and "a few" particles replaced in every frame
    paper_cfg = dataclasses.replace(cfg, reseed=dataclasses.replace(
        cfg.reseed, single_landmark=False, distances="corrected",
        min_fraction=PAPER_RESEED_FRACTION, min_every=1, max_fraction=PAPER_RESEED_FRACTION))
    behaviour = BehaviourConfig()
    return {
        "paper": ex.Setup(field, paper_cfg, cal, sim_cfg, behaviour),
        OURS: ex.Setup(field, cfg, cal, sim_cfg, behaviour),
    }


def make_marker_setups(args):
    """The corridor setup: the map, the scanner's range, the paper's 10000 particles."""
    from hal.sim.corridor_sim import CorridorSimConfig
    from hal.sim.scanner_sim import ScannerConfig
    from onboard.laser.occupancy_map import load_map
    from onboard.laser.scan_localizer import ScanFilterConfig
    from onboard.laser.scan_model import ScanModelConfig

    map_path = args.map or "corridor"
    load_map(map_path)  # a bad map is one error here, not one per worker; builds the cache once
    particles = args.particles or (2000 if args.quick else 10000)
    sim = CorridorSimConfig(scanner=ScannerConfig(max_range=args.max_range))
    cfg = ScanFilterConfig(particles=particles, model=ScanModelConfig(max_range=args.max_range))
    return {"corridor": mx.CorridorSetup(map_path, sim, cfg)}


def plan(name, runs, seed, minutes, quick):
    """The list of tasks (experiment, key, setup name, function name, args)."""
    if name in MARKER_NAMES:
        from tools.experiments.marker_report import plan_markers

        return plan_markers(name, runs, seed, quick)
    tasks = []
    names = LEGGED_NAMES[:-1] if name == "all" else (name,)
    conditions = list(CONDITIONS) + [OURS]
    for exp in names:
        if exp == "accuracy":
            for c in conditions:
                for k in range(runs):
                    tasks.append((exp, c, _setup(c), "run_accuracy", (_cond(c), seed + k)))
        elif exp == "stability":
            points = range(0, 14, 4) if quick else range(14)
            for c in CONDITIONS:
                for k in range(1 if quick else runs):
                    for i in points:
                        tasks.append((exp, c, "paper", "run_stability", (c, seed + 100 * k + i, i)))
        elif exp == "keeper":
            for key, extended in (("none", False), ("emm", True)):
                for k in range(runs):
                    tasks.append((exp, key, "paper", "run_keeper", (extended, seed + k)))
        elif exp == "recovery":
            seconds = 60.0 * minutes / runs
            for d in DISTURBANCES:
                for c in RECOVERY_CONDITIONS:
                    for k in range(runs):
                        tasks.append((exp, f"{c}/{d}", _setup(c), "run_recovery", (_cond(c), d, seed + k, seconds)))
    return tasks


def _setup(c):
    return OURS if c == OURS else "paper"


def _cond(c):
    return "all" if c == OURS else c


_SETUPS = None


def _init(setups):
    global _SETUPS
    _SETUPS = setups
    # A forked worker inherits its parent's Python handlers; one that catches SIGTERM would
    # outlive the pool's terminate() and hang its join.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _work(task):
    exp, key, setup, fn, fargs = task
    module = mx if exp.startswith("markers") else ex
    return exp, key, getattr(module, fn)(_SETUPS[setup], *fargs)


def _require_tools_extra():
    for module in ("scipy", "matplotlib"):
        try:
            __import__(module)
        except ImportError:
            raise LeggedMclError(f"experiment needs {module} for its report: pip install -e '.[tools]'") from None


def run(args):
    _require_tools_extra()
    runs = args.runs if args.runs is not None else (2 if args.quick else 10)
    minutes = args.minutes if args.minutes is not None else (2.0 if args.quick else 120.0)
    if runs < 1 or minutes <= 0 or args.jobs < 1:
        raise LeggedMclError("--runs and --jobs must be >= 1 and --minutes > 0")
    markers = args.name in MARKER_NAMES
    if markers and (args.particles is not None and args.particles < 3 or not args.max_range > 0):
        raise LeggedMclError("--particles must be >= 3 and --max-range > 0")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise LeggedMclError(f"{out}: cannot create: {e.strerror}") from None
    start = time.perf_counter()
    setups = make_marker_setups(args) if markers else make_setups(args)
    tasks = plan(args.name, runs, args.seed, minutes, args.quick)
    results = {}
    ctx = get_context("fork") if "fork" in get_all_start_methods() else get_context()
    with ctx.Pool(args.jobs, initializer=_init, initargs=(setups,)) as pool:
        done = pool.imap_unordered(_work, tasks, chunksize=1)
        for exp, key, res in _progress(done, len(tasks)):
            results.setdefault(exp, {}).setdefault(key, []).append(res)
    for exp in results.values():  # completion order is arbitrary: sort each condition's runs
        for key in exp:
            exp[key].sort(key=lambda r: json.dumps(r, sort_keys=True))
    elapsed = time.perf_counter() - start
    meta = {"command": "legged-mcl " + " ".join(sys.argv[1:]),
            "name": args.name, "runs": runs, "seed": args.seed, "quick": args.quick,
            "jobs": args.jobs, "seconds": round(elapsed, 1), "date": time.strftime("%Y-%m-%d")}
    if markers:
        from tools.experiments.marker_report import write_marker_report

        corridor = setups["corridor"]
        meta.update(map=os.path.relpath(corridor.map_path), particles=corridor.filter.particles, max_range=args.max_range,
                    speed=corridor.speed)
        checks = write_marker_report(out, results, meta)
    else:
        from tools.experiments.experiment_report import write_report

        meta.update(minutes=minutes, calibration=setups["paper"].calibration.to_dict())
        checks = write_report(out, results, meta)
    print(f"wrote {out / 'report.md'}, {out / 'results.json'} and plots in {elapsed:.0f} s")
    for line in checks:
        print(line)
    return 0


def _progress(iterable, total):
    try:
        from tqdm import tqdm
    except ImportError:  # the tools extra is not installed: plain count
        for k, item in enumerate(iterable, 1):
            if k % max(1, total // 20) == 0 or k == total:
                print(f"  {k}/{total} runs", file=sys.stderr, flush=True)
            yield item
        return
    yield from tqdm(iterable, total=total, unit="run", file=sys.stderr, disable=None)
