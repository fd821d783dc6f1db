"""Options shared by several subcommands, and what they resolve to."""

import base64
import contextlib
import dataclasses
import math
import os
import sys
import tempfile
from pathlib import Path

from onboard.landmarks.config import CONDITIONS, apply_condition
from onboard.runtime.config import load_config
from onboard.landmarks.distance_correction import load_calibration
from onboard.errors import ConfigError, LeggedMclError


def add_filter_options(p, seed_help="seed of the filter's random numbers", seed_default=0):
    p.add_argument("--config", metavar="CFG", help="robot config TOML ([filter] table; default: built-in defaults)")
    p.add_argument("--condition", choices=list(CONDITIONS), help="the paper's condition: sets history / distance_updates / distance_correction")
    p.add_argument("--calibration", metavar="CAL", help="distance-correction TOML (eq. 11); without one, raw distances are not used (bearings and the landmark history: the paper's hst), unless the log says its distances are metric")
    p.add_argument("--seed", type=int, default=seed_default, help=seed_help)
    p.add_argument("--particles", type=int, help="override the particle count")


def filter_config(args):
    """The FilterConfig the options ask for."""
    cfg = load_config(args.config)
    if args.condition:
        cfg = apply_condition(cfg, args.condition)
    if getattr(args, "particles", None) is not None:
        if args.particles < 1:
            raise ConfigError(f"--particles must be >= 1, got {args.particles}")
        cfg = dataclasses.replace(cfg, particles=args.particles)
    return cfg


def calibration(args):
    return load_calibration(args.calibration)


def for_json(value):
    """`value` ready for JSON: bytes as base64 strings (key `<key>_base64`),
    NaN and infinities as null, tuples as lists."""
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if isinstance(v, (bytes, bytearray)):
                out[f"{k}_base64"] = base64.b64encode(v).decode("ascii")
            else:
                out[k] = for_json(v)
        return out
    if isinstance(value, (list, tuple)):
        return [for_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@contextlib.contextmanager
def atomic_path(path, force=False):
    """A temporary path beside `path` to write to, moved to `path` when the block ends
    without an exception, removed otherwise: a failed run never destroys a file the user
    had. The one overwrite rule of every command (docs/log-format.md, "Writing files"):
    an existing `path` is refused unless `force` (--force); without it the file is put
    in place by a hard link, which fails if another command put one there meanwhile,
    so of two commands writing one new file at once one wins and the other says so."""
    path = Path(path)
    if not force and os.path.lexists(path):
        raise LeggedMclError(f"{path}: exists; give --force to replace it")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # the mode open() would have given, not mkstemp's 600
    except OSError as e:
        raise LeggedMclError(f"{path}: cannot write: {e.strerror}") from None
    try:
        yield tmp
        if force:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # atomic: EEXIST when another command got there first
            except FileExistsError:
                raise LeggedMclError(f"{path}: written by another command meanwhile; give --force to replace it") \
                    from None
            except OSError:  # a filesystem without hard links (FAT on a robot's card): check, then rename
                if os.path.lexists(path):
                    raise LeggedMclError(f"{path}: appeared meanwhile; give --force to replace it") from None
                os.replace(tmp, path)
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def refuse_existing(path, force=False):
    """The overwrite rule's check, before a command does its work: LeggedMclError when
    `path` exists and not `force` (atomic_path checks again when it puts the file in place)."""
    if path and not force and os.path.lexists(path):
        raise LeggedMclError(f"{path}: exists; give --force to replace it")


@contextlib.contextmanager
def atomic_output(path, mode="w", force=False):
    """A file object for writing `path` that puts it in place only on success (atomic_path)."""
    with atomic_path(path, force) as tmp, open(tmp, mode) as f:
        yield f


def warn_damage(reader):
    """The one line every command prints for a damaged log (docs/log-format.md, "Damaged logs")."""
    if reader.warning:
        print(f"warning: {reader.warning}", file=sys.stderr)


def shared_data(sub):
    """The folder `sub` (aibo, carmen, maps) of the real data given beside the project: under
    $LEGGED_MCL_SHARED_DATA, ../shared/data (from here or from the checkout) or /work/shared/data;
    None when it is not there."""
    root = Path(__file__).resolve().parents[1]
    for base in (os.environ.get("LEGGED_MCL_SHARED_DATA"), "../shared/data", root.parent / "shared" / "data",
                 "/work/shared/data"):
        if base and (Path(base) / sub).is_dir():
            return Path(base) / sub
    return None
