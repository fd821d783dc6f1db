"""A simulated robot walks a figure-8 and is kicked about (collisions and
kidnaps in turn); the filter localizes it live. Prints a progress line every
few simulated seconds and an error summary at the end."""

import math
import time

from hal.sim.scenarios import simulate
from hal.sim.simulator import SimConfig
from onboard.angles import wrap_one
from onboard.errors import LeggedMclError
from onboard.landmarks.field import load_field
from onboard.runtime.driver import replay
from onboard.runtime.settings import build_driver, landmark_settings

from tools.common import add_filter_options, calibration, filter_config
from tools.metrics import format_errors, pose_errors
from tools.experiments.sim_calibration import simulated_calibration

VISION_CALIBRATION_SECONDS = 20.0  # s of rendered frames the vision demo fits its distance calibration on


def add_arguments(p):
    p.add_argument("--seconds", type=float, default=120.0, help="simulated time (s)")
    p.add_argument("--every", type=float, default=30.0, help="seconds between disturbances")
    p.add_argument("--field", help="field name or TOML path (default: the paper's field)")
    p.add_argument("--progress", type=float, default=5.0, help="simulated seconds between progress lines")
    p.add_argument("--vision", action="store_true", help="render camera frames and localize through vision "
                   "(image-level simulator: about 20 ms a frame rendered and seen on this project's 2-core machine; "
                   f"the distance calibration is first fitted on {VISION_CALIBRATION_SECONDS:g} s of rendered frames, "
                   "about 10 s there)")
    add_filter_options(p, seed_help="seed of the simulated run (the filter uses it too)")


def run(args):
    for name in ("seconds", "every", "progress"):
        value = getattr(args, name)
        if not (value > 0 and math.isfinite(value)):
            raise LeggedMclError(f"--{name} must be a number > 0, got {value:g}")
    field = load_field(args.field)
    cfg = filter_config(args)
    if args.condition is None and args.config is None:
        print("condition all (history, distance updates, distance correction); --condition to change")
    start = time.perf_counter()
    cal = calibration(args)
    camera = "frames" if args.vision else "landmarks"
    if args.vision:
        print("camera frames rendered at 208x160 and segmented by vision (the simulator's colour table)")
    if cfg.distance_correction and not args.calibration:
        cal = simulated_calibration(field, camera=camera, seconds=VISION_CALIBRATION_SECONDS if args.vision else 120.0)
        lo, hi = cal.valid_range
        print(f"fitted the distance correction on a separate simulated calibration run: "
              f"actual = {' + '.join(f'{c:.4g} X^{k}' for k, c in enumerate(cal.coefficients))} "
              f"for measured {lo:.2f}..{hi:.2f} m")
    records = simulate(field, "figure-8", args.seconds, seed=args.seed, sim_cfg=SimConfig(), disturbance="mixed",
                       every=args.every, camera=camera)
    next(records)  # the header: the field is ours
    driver = build_driver(landmark_settings(field, cfg, cal, args.seed))
    steps, next_print, event = [], 0.0, ""
    for rec, step in replay(driver, records):
        if rec["type"] == "disturbance":
            event = f"  <- {rec['kind']}"
            print(f"t={rec['t']:6.1f} s  disturbance: {rec['kind']}")
        if step is None:
            continue
        steps.append(step)
        if step.t >= next_print:
            next_print += args.progress
            e, tr = step.estimate, step.truth
            err = math.hypot(e.x - tr[0], e.y - tr[1])
            dth = math.degrees(abs(wrap_one(e.theta - tr[2])))
            print(f"t={step.t:6.1f} s  estimate ({e.x:+.2f}, {e.y:+.2f}, {math.degrees(e.theta):+6.1f} deg)  "
                  f"truth ({tr[0]:+.2f}, {tr[1]:+.2f}, {math.degrees(tr[2]):+6.1f} deg)  "
                  f"error {100 * err:5.1f} cm {dth:5.1f} deg  confidence {e.confidence:.2f}{event}")
            event = ""
    pos, ang = pose_errors(steps)
    elapsed = time.perf_counter() - start
    s = driver.loc.stats
    print(f"done: {args.seconds:g} s simulated in {elapsed:.1f} s, {cfg.particles} particles, "
          f"{s.observations} observations, {s.reseeded} particles reseeded")
    print(format_errors(pos, ang))
