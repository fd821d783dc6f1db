"""`legged-mcl`: one command, with subcommands. Errors a user can cause print
one line and exit 2; nothing a user does should show a traceback."""

import argparse
import sys

from onboard import __version__
from onboard.errors import LeggedMclError

from tools.commands import bench
from tools.commands import calib_cmd
from tools.commands import control_cmd
from tools.commands import demo
from tools.commands import experiment_cmd
from tools.commands import export_cmd
from tools.commands import fake_controller
from tools.commands import keys_cmd
from tools.commands import listen_cmd
from tools.commands import plot_cmd
from tools.commands import replay_cmd
from tools.commands import run_cmd
from tools.commands import sim_cmd
from tools.commands import soak
from tools.viewer import view_cmd

COMMANDS = {
    "demo": demo,
    "sim": sim_cmd,
    "replay": replay_cmd,
    "bench": bench,
    "calib": calib_cmd,
    "experiment": experiment_cmd,
    "run": run_cmd,
    "listen": listen_cmd,
    "fake-controller": fake_controller,
    "view": view_cmd,
    "export": export_cmd,
    "plot": plot_cmd,
    "soak": soak,
    "keys": keys_cmd,
    "control": control_cmd,
}


def build_parser():
    parser = argparse.ArgumentParser(prog="legged-mcl", description="Vision-based Monte Carlo Localization for legged robots.")
    parser.add_argument("--version", action="version", version=f"legged-mcl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module in COMMANDS.items():
        p = sub.add_parser(name, help=module.HELP, description=module.__doc__)
        module.add_arguments(p)
        p.set_defaults(run=module.run)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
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
