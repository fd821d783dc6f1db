"""The deploy steps that run on the robot, as command-line steps: `check`, `install`
and the installer's second step `activate` (run in the new release's venv).
`python -m onboard.deploy` and the bundle's install.py run them without the
`legged-mcl` command; `legged-mcl deploy` adds `bundle` beside them."""

import argparse
import sys

from onboard.deploy import check, install
from onboard.errors import LeggedMclError


def add_steps(sub):
    """The robot's steps as sub-parsers of `sub`; each sets `step` to its function."""
    c = sub.add_parser("check", help="check this robot and its installed release (PASS / WARN / FAIL)")
    check.add_arguments(c)
    c.set_defaults(step=check.run)
    i = sub.add_parser("install", help="install a bundle offline under a prefix and write the systemd unit")
    install.add_arguments(i)
    i.set_defaults(step=install.run)
    a = sub.add_parser("activate", help="(the installer's second step) validate a release, write its unit, switch to it")
    a.add_argument("--prefix", required=True)
    a.add_argument("--release", required=True)
    a.add_argument("--unit-dir")
    a.add_argument("--user")
    a.add_argument("--keep", type=int, default=3)
    a.set_defaults(step=lambda args: install.activate(args.release, args.prefix, args.unit_dir, args.user, args.keep)
                   or 0)


def main(argv=None, prog="python -m onboard.deploy"):
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    add_steps(p.add_subparsers(dest="deploy_command", metavar="STEP", required=True))
    args = p.parse_args(argv)
    try:
        return args.step(args)
    except LeggedMclError as e:
        print(f"{args.deploy_command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{args.deploy_command}: error: {e.filename or ''}: {e.strerror}", file=sys.stderr)
        return 2
