"""Load TOML files into dataclasses, with one-line errors naming file and key.

Every configuration in legged-mcl is a (possibly nested) dataclass whose
defaults are the documented defaults; a TOML file overrides any subset of
them. Unknown keys, wrong types and non-finite numbers are rejected here;
range checks live in each dataclass's `validate()` method.
"""

import dataclasses
import json
import math
import tomllib
import typing
from pathlib import Path

from onboard.errors import ConfigError
from onboard.safe_files import read_regular

MAX_TOML_BYTES = 1024 * 1024  # a robot, field or calibration file is a few kB


def read_toml(path) -> dict:
    """Parse a TOML file; raise ConfigError (one line) on a missing file or bad syntax."""
    path = Path(path)
    try:
        return tomllib.loads(read_regular(path, MAX_TOML_BYTES, text=True))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a TOML file (binary, not text: a log?)") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from None


def check_number(value, where: str, *, positive=False, nonnegative=False) -> float:
    """Return `value` as a finite float or raise ConfigError naming `where`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{where}: must be finite, got {value}")
    if positive and value <= 0:
        raise ConfigError(f"{where}: must be > 0, got {value}")
    if nonnegative and value < 0:
        raise ConfigError(f"{where}: must be >= 0, got {value}")
    return value


def _convert(value, hint, where: str):
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table")
        return from_table(hint, value, where)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float:
        return check_number(value, where)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected an array")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _convert(value, args[0], where)
    raise TypeError(f"unsupported config type {hint} at {where}")  # a programming error


def from_table(cls, table: dict, where: str):
    """Build dataclass `cls` from a TOML table, defaults for missing keys.

    `where` prefixes error messages, e.g. "ers7.toml: [motion]".
    """
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in table:
        if key not in names:
            raise ConfigError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in table:
            kwargs[f.name] = _convert(table[f.name], hints[f.name], f"{where}.{f.name}")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ValueError as e:
            raise ConfigError(f"{where}: {e}") from None
    return obj


def check_nonneg(obj, *names):
    for n in names:
        if getattr(obj, n) < 0:
            raise ValueError(f"{n} must be >= 0, got {getattr(obj, n)}")


def check_positive(obj, *names):
    for n in names:
        if getattr(obj, n) <= 0:
            raise ValueError(f"{n} must be > 0, got {getattr(obj, n)}")


def _toml_value(value, where):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if value != value else ("inf" if value > 0 else "-inf"))
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are TOML basic-string escapes
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v, f"{where}[]") for v in value) + "]"
    raise TypeError(f"{where}: cannot write {type(value).__name__} as TOML")  # a programming error


def dumps(data: dict, comment="") -> str:
    """TOML text of nested tables of numbers, strings, booleans and arrays of them
    (a config's `dataclasses.asdict`); `tomllib.loads` gives `data` back."""
    lines = [f"# {line}" for line in comment.splitlines()]

    def table(name, values):
        scalars = {k: v for k, v in values.items() if not isinstance(v, dict)}
        if name and (scalars or not values):
            lines.extend(["", f"[{name}]"])
        lines.extend(f"{k} = {_toml_value(v, f'{name}.{k}')}" for k, v in scalars.items())
        for k, v in values.items():
            if isinstance(v, dict):
                table(f"{name}.{k}" if name else k, v)

    table("", data)
    return "\n".join(lines).lstrip("\n") + "\n"
