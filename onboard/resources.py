"""What ships inside the package (onboard/data/): fields, robot configs, maps
and the simulator's colour table, found with importlib.resources so that a
non-editable install finds them wherever it is. A user names one by its
shipped name (`paper`, `ers7`, `corridor`) or gives a path."""

from importlib import resources
from pathlib import Path

from onboard.errors import ConfigError

KINDS = {"fields": ".toml", "configs": ".toml", "maps": ".yaml"}  # shipped kind -> file suffix of its entries


def shipped_path(kind, filename) -> Path:
    """The path of a shipped data file (onboard/data/<kind>/<filename>). The
    package is installed as files (a wheel or a checkout), never zipped."""
    return Path(str(resources.files("onboard") / "data" / kind / filename))


def shipped_names(kind):
    """The names of the shipped entries of a kind (e.g. fields: paper)."""
    suffix = KINDS[kind]
    return sorted(p.name[: -len(suffix)] for p in (resources.files("onboard") / "data" / kind).iterdir()
                  if p.name.endswith(suffix) and not p.name.endswith(f"-points{suffix}"))


def resolve(kind, name_or_path) -> Path:
    """A path as given when it exists (or has the kind's suffix), else the shipped
    entry of that name; ConfigError naming the known ones when there is none."""
    path = Path(str(name_or_path))
    suffix = KINDS[kind]
    if path.exists() or path.suffix == suffix or "/" in str(name_or_path):
        return path
    shipped = shipped_path(kind, f"{name_or_path}{suffix}")
    if shipped.exists():
        return shipped
    singular = kind.rstrip("s")
    raise ConfigError(f"unknown {singular} '{name_or_path}' (shipped: {', '.join(shipped_names(kind))}; "
                      f"or give a {suffix} path)")


def portable(kind, name_or_path) -> str:
    """How a log names a data file: a shipped name as it is (found again wherever
    the package is installed), anything else as an absolute path."""
    path = resolve(kind, name_or_path)
    if path == shipped_path(kind, f"{name_or_path}{KINDS[kind]}"):
        return str(name_or_path)
    return str(path.absolute())
