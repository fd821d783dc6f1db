"""Simulate a run of the landmark-level simulator and record it as a log."""

from hal.sim.scenarios import CAMERAS, DISTURBANCES, SCENARIOS, simulate
from hal.sim.simulator import load_sim_config
from onboard.errors import LeggedMclError
from onboard.landmarks.field import load_field
from onboard.logs.log_format import LogWriter
from tools.common import atomic_path



def add_arguments(p):
    p.add_argument("--scenario", choices=SCENARIOS, default="figure-8")
    p.add_argument("--seconds", type=float, default=60.0, help="simulated time (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", metavar="LOG", required=True, help="log file to write (never over a file without --force)")
    p.add_argument("--force", action="store_true", help="replace LOG if it exists")
    p.add_argument("--field", help="field name or TOML path (default: the paper's field)")
    p.add_argument("--sim-config", metavar="TOML", help="simulator noise settings ([sim] table)")
    p.add_argument("--disturbance", choices=DISTURBANCES, default="none")
    p.add_argument("--every", type=float, default=30.0, help="seconds between disturbances")
    p.add_argument("--hold", type=float, default=5.0, help="seconds a collision holds the body")
    p.add_argument("--camera", choices=CAMERAS, default="landmarks",
                   help="landmark observations, or rendered 208x160 YCbCr frames (about 100 kB each)")


def run(args):
    if not args.seconds > 0:
        raise LeggedMclError(f"--seconds must be > 0, got {args.seconds}")
    if not args.every > 0:
        raise LeggedMclError(f"--every must be > 0, got {args.every}")
    field = load_field(args.field)
    cfg = load_sim_config(args.sim_config)
    frames = observations = 0
    # written beside and renamed when complete: an existing log is replaced only by a whole new one
    with atomic_path(args.record, force=args.force) as tmp, LogWriter(tmp) as writer:
        for rec in simulate(field, args.scenario, args.seconds, args.seed, cfg, args.disturbance, args.every, args.hold,
                            camera=args.camera):
            writer.write(rec)
            if rec["type"] in ("landmarks", "frame"):
                frames += 1
                observations += len(rec.get("observations", ()))
    seen = ("rendered camera images" if args.camera == "frames"
            else f"{observations / max(frames, 1):.2f} observations per frame")
    print(f"wrote {args.record}: {writer.records} records, {frames} frames, "
          f"{seen}, {args.seconds:g} s of {args.scenario}"
          + (f" with {args.disturbance} every {args.every:g} s" if args.disturbance != "none" else ""))
