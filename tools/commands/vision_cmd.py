"""Vision on camera frames from files: each frame's detections, and the candidates it
rejected and why (docs/architecture.md, "Vision").

  legged-mcl vision FRAME... [--table TABLE] [--pixels ycbcr|rgb] [--json] [--segmented DIR]

Frames: PNG or PPM (`--pixels ycbcr`, the default: the channels are Y, Cb, Cr, as
Tekkotsu stores the ERS-7's frames; `--pixels rgb`: an ordinary RGB image,
converted), or the robot's raw interleaved YCbCr (`.yuv`, `.raw`). The table: a
colour table file (`calib colors`), or a rUNSWift `.cal` imported on the fly
(`--map` as for `calib colors --import-runswift`); default: the robot config's, else
the simulator's. The head's pan and tilt at capture are `--pan` and `--tilt` (rad).
With `--json`, one line per frame: {"frame": path, "detections": [...], "rejected": {...}}.
"""

import json
import os


def add_arguments(p):
    p.add_argument("frames", nargs="+", metavar="FRAME")
    p.add_argument("--table", metavar="TABLE", help="colour table (.msgpack) or a rUNSWift .cal")
    p.add_argument("--map", metavar="THEIRS=OURS,...", help="with a .cal table: its classes' names here")
    p.add_argument("--pixels", choices=("ycbcr", "rgb"), default="ycbcr", help="what a PNG's channels hold")
    p.add_argument("--config", metavar="ROBOT.toml", help="robot config ([camera], [vision], [runtime] colour_table)")
    p.add_argument("--field", help="field name or TOML (default: the robot config's)")
    p.add_argument("--pan", type=float, default=0.0, help="head pan at capture (rad)")
    p.add_argument("--tilt", type=float, default=0.0, help="head tilt at capture (rad, nose down positive)")
    p.add_argument("--json", action="store_true", help="one JSON line per frame")
    p.add_argument("--segmented", metavar="DIR", help="write each frame's segmentation as DIR/<frame>.segmented.png")


def load_table(path, mapping=None):
    """A colour table file, or a rUNSWift .cal imported with `mapping` ('THEIRS=OURS,...')."""
    from onboard.errors import LeggedMclError
    from onboard.vision.colour_table import load_colour_table

    if str(path).endswith(".cal"):
        from calib.colours import ColourSamplesError, load_runswift

        try:
            return load_runswift(path, mapping)
        except ColourSamplesError as e:
            raise LeggedMclError(str(e)) from None
    if mapping:
        raise LeggedMclError("--map is for a rUNSWift .cal table")
    return load_colour_table(path)


def run(args):
    import math

    from onboard.errors import LeggedMclError
    from onboard.landmarks.field import load_field
    from onboard.runtime.config import load_robot_config
    from onboard.vision.detector import SIM_COLOUR_TABLE, Vision
    from tools.frames import read_frame, segmented_rgb, write_png

    if not all(math.isfinite(a) and abs(a) <= 2 * math.pi for a in (args.pan, args.tilt)):
        raise LeggedMclError("--pan and --tilt must be angles in radians")
    robot = load_robot_config(args.config)
    field = load_field(args.field or robot.runtime.field)
    table = load_table(args.table or robot.runtime.colour_table or SIM_COLOUR_TABLE, args.map)
    vision = Vision(field, table, robot.camera, robot.vision)
    for line in vision.warnings:
        print(f"warning: {line}", file=__import__("sys").stderr)
    if args.segmented:
        os.makedirs(args.segmented, exist_ok=True)
    cam = robot.camera
    total = 0
    for path in args.frames:
        frame = read_frame(path, args.pixels, cam.width, cam.height)
        if frame.shape[:2] != (cam.height, cam.width):
            raise LeggedMclError(f"{path}: {frame.shape[1]}x{frame.shape[0]}, the camera model's frames are "
                                 f"{cam.width}x{cam.height} ([camera] width, height)")
        before = dict(vision.rejected)
        found = vision.observe(frame, args.pan, args.tilt)
        total += len(found)
        rejected = {k: v - before[k] for k, v in vision.rejected.items() if v > before[k]}
        if args.json:
            print(json.dumps({"frame": path, "detections": [dict(d, confidence=float(d["confidence"])) for d in found],
                              "rejected": rejected}))
        else:
            what = "; ".join(f"{d['landmark']} at {math.degrees(d['bearing']):+.1f} deg, "
                             + (f"{d['distance']:.2f} m" if d["distance"] is not None else "no distance")
                             + f", confidence {float(d['confidence']):.2f}" for d in found) or "no landmark"
            why = ", ".join(f"{k} {v}" for k, v in rejected.items())
            print(f"{path}: {what}" + (f" (rejected: {why})" if why else ""))
        if args.segmented:
            out = os.path.join(args.segmented, os.path.basename(path) + ".segmented.png")
            write_png(out, segmented_rgb(table.segment(frame), table.classes))
    if not args.json:
        print(f"{len(args.frames)} frames, {total} detections; rejected in all: "
              + (", ".join(f"{k} {v}" for k, v in vision.rejected.items() if v) or "none"))
    return 0
