"""`legged-mcl`: one command, with subcommands. Errors a user can cause print
one line and exit 2; nothing a user does should show a traceback."""

import argparse
import importlib
import sys

from onboard import __version__
from onboard.errors import LeggedMclError

COMMANDS = {  # name: (module, one-line help); a command's module is imported only when it runs
    "demo": ("tools.commands.demo", "localize a simulated robot live, with disturbances"),
    "sim": ("tools.commands.sim_cmd", "simulate a run and record it as a log"),
    "replay": ("tools.commands.replay_cmd", "run the filter over a log and write its estimates (--verify: check them against the robot's)"),
    "bench": ("tools.commands.bench", "measure the cost of a filter cycle"),
    "calib": ("tools.commands.calib_cmd", "distance calibration: samples from logs, polynomial fit"),
    "experiment": ("tools.commands.experiment_cmd", "reproduce the papers' experiments (legged Tables I-VI; corridor markers cases 1-3)"),
    "run": ("tools.commands.run_cmd", "run the on-board localization loop (HAL backend by URL, telemetry, recording)"),
    "listen": ("tools.commands.listen_cmd", "print a live summary of a robot's telemetry"),
    "fake-controller": ("tools.commands.fake_controller", "emulate a joint controller on a pseudo-terminal (for trying the serial backend)"),
    "view": ("tools.viewer.view_cmd", "view a log or a live robot in the browser (particles, estimate, observations, strip charts)"),
    "info": ("tools.commands.info_cmd", "what a log holds: duration, robot, field or map, records per type and rate, gaps, bad records, whether it verifies"),
    "export": ("tools.commands.export_cmd", "convert a log to MCAP (Foxglove's schemas; own records json or msgpack)"),
    "bridge": ("tools.commands.bridge_cmd", "serve a robot's telemetry to Foxglove (its WebSocket protocol), live"),
    "plot": ("tools.commands.plot_cmd", "PNG plots of a run: trajectory vs truth, error, particle count, cycle time"),
    "soak": ("tools.commands.soak", "run the runtime under injected faults and report what it survived"),
    "keys": ("tools.commands.keys_cmd", "make a CURVE key pair for the control channel"),
    "control": ("tools.commands.control_cmd", "send a command over the robot's authenticated control channel"),
    "vision": ("tools.commands.vision_cmd", "vision on camera frames from files (PNG, PPM, raw YCbCr): detections and rejections"),
    "import": ("tools.commands.import_cmd", "import other robots' logs (CARMEN, ROS bags) into the log format"),
    "map": ("tools.commands.map_cmd", "occupancy maps: build one from a log with poses (map_server form)"),
    "deploy": ("tools.commands.deploy_cmd", "deploy on a robot: bundle (here), install and check (there)"),
}


ROBOT_LIKE = {"soak"}  # commands whose process measures the loop as the robot runs it: no OpenSSL, as python -m onboard


def build_parser(command=None):
    """The CLI's parser; only `command`'s module is imported and given its arguments
    (`legged-mcl --help` imports no simulator, scipy or matplotlib)."""
    from tools.help_format import HelpFormatter

    parser = argparse.ArgumentParser(prog="legged-mcl", description="Vision-based Monte Carlo Localization for legged robots.")
    parser.add_argument("--version", action="version", version=f"legged-mcl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        if name != command:
            sub.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=module.__doc__, formatter_class=HelpFormatter)
        module.add_arguments(p)
        p.set_defaults(run=module.run)
    return parser


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in ROBOT_LIKE:
        from onboard import without_openssl

        without_openssl()
    if command in COMMANDS:  # a command may spell one of its steps in two words (calib odometry collect)
        argv = getattr(importlib.import_module(COMMANDS[command][0]), "canonical_argv", lambda a: a)(argv)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    try:
        return args.run(args) or 0
    except LeggedMclError as e:
        print(f"legged-mcl {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"legged-mcl {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
