"""Deploy on a robot: `bundle` (here: the wheels, the robot's files, a manifest),
`install` (on the robot, offline: a venv, the systemd unit, the recordings folder)
and `check` (on the robot: its Python, libraries, devices, disk, clock, and a
self-benchmark against the frame period). docs/deploy.md is the how-to.

  legged-mcl deploy bundle --robot ROBOT.toml --calibration CAL.toml --out BUNDLE [--platform TAG]
  python3 BUNDLE/install.py --prefix /opt/legged-mcl        (on the robot; or `legged-mcl deploy install`)
  /opt/legged-mcl/current/venv/bin/legged-mcl deploy check --prefix /opt/legged-mcl
"""

from onboard.deploy.cli import add_steps


def add_arguments(p):
    sub = p.add_subparsers(dest="deploy_command", metavar="STEP", required=True)
    b = sub.add_parser("bundle", help="make a bundle a robot without network installs from")
    b.add_argument("--robot", required=True, metavar="ROBOT.toml", help="the robot config (a path or a shipped name)")
    b.add_argument("--field", metavar="FIELD", help="a field TOML or shipped name (default: the robot's [runtime] field)")
    b.add_argument("--calibration", required=True, metavar="CAL.toml", help="the robot's distance calibration")
    b.add_argument("--colours", metavar="TABLE", help="vision's colour table (default: the robot's, else the simulator's)")
    b.add_argument("--map", metavar="YAML", help="a laser robot's map_server map (YAML and image)")
    b.add_argument("--platform", action="append", default=[], metavar="TAG",
                   help="the target's wheel platform, e.g. manylinux2014_aarch64 (repeatable; default: this machine)")
    b.add_argument("--python", metavar="X.Y", help="the target's Python version (default: this one's)")
    b.add_argument("--index-url", metavar="URL", help="where pip finds the libraries' wheels (default: PyPI; e.g. "
                                                      "https://www.piwheels.org/simple for 32-bit ARM)")
    b.add_argument("--find-links", action="append", default=[], metavar="DIR",
                   help="also look for wheels in DIR (repeatable)")
    b.add_argument("--no-index", action="store_true", help="only --find-links: no index at all (an offline laptop)")
    b.add_argument("--out", required=True, metavar="DIR", help="the bundle's folder")
    b.add_argument("--force", action="store_true", help="replace an existing DIR (only once the new bundle is complete)")
    b.add_argument("--bench-seconds", type=float, default=4.0, help="seconds of simulated input for the self-benchmark")
    b.set_defaults(step=_bundle)
    add_steps(sub)  # install, check (and the installer's own activate): onboard/deploy/cli.py


def run(args):
    return args.step(args)


def _pip_sources(args):
    """pip download's options for where the wheels come from."""
    out = ["--index-url", args.index_url] if args.index_url else []
    for folder in args.find_links:
        out += ["--find-links", folder]
    return out + (["--no-index"] if args.no_index else [])


def _bundle(args):
    import os

    from onboard.errors import DeployError
    from tools.deploy.bundle import make_bundle

    if not 0.5 <= args.bench_seconds <= 60:
        raise DeployError("--bench-seconds must be in 0.5..60")
    manifest = make_bundle(args.robot, args.out, args.calibration, field=args.field, colours=args.colours,
                           map_yaml=args.map, platforms=args.platform, python=args.python, force=args.force,
                           bench_seconds=args.bench_seconds, sources=_pip_sources(args),
                           report=lambda line: print(line, flush=True))
    size = sum(e["bytes"] for e in manifest["files"].values()) + os.path.getsize(os.path.join(args.out, "manifest.json"))
    print(f"bundle {args.out}: {len(manifest['files'])} files, {size / 2**20:.1f} MB "
          f"(legged-mcl {manifest['package']['version']}, {manifest['code']['describe']})")
    return 0
