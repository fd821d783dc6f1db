"""The field: its size and the landmarks the robot localizes against.

Frame: origin at the field centre, x along the long axis, y to the left,
theta counter-clockwise; metres. A field is one TOML file (see
`onboard/data/fields/paper.toml`); `load_field` validates it and `field_from_dict` builds
one from the same keys (used for fields inlined in a log header).
"""

from dataclasses import dataclass, field as dc_field

import numpy as np

from onboard.errors import ConfigError
from onboard.logs.records import is_landmark_id
from onboard.resources import resolve
from onboard.tomlconf import check_number, read_toml

LANDMARK_KINDS = ("beacon", "goal", "marker")
DEFAULT_FIELD = "paper"


@dataclass(frozen=True)
class Landmark:
    """One landmark. x, y in the field frame (m); height: its physical height (m),
    what vision's similar-triangles distance is computed from. `unique = False`
    means several landmarks look alike (e.g. reflective markers): an observation
    of one cannot say which."""

    id: str | int
    kind: str
    x: float
    y: float
    height: float
    unique: bool = True
    # Appearance, for vision: colour classes top to bottom (a beacon's two bands,
    # a goal's one colour) and the physical width (m). Empty / 0: not seen by vision.
    colors: tuple = ()
    width: float = 0.0
    base: float = 0.0  # m above the ground of the coloured part's bottom (a beacon's pole; 0 for a goal)


@dataclass(frozen=True)
class Field:
    """A field of `length` x `width` m (inside the lines), with `border` m of
    walkable carpet beyond the lines on every side."""

    name: str
    length: float
    width: float
    landmarks: tuple
    border: float = 0.3
    # Derived arrays for the vectorized models (filled in __post_init__).
    xy: np.ndarray = dc_field(init=False, repr=False, compare=False)
    index: dict = dc_field(init=False, repr=False, compare=False)

    def __post_init__(self):
        xy = np.array([[lm.x, lm.y] for lm in self.landmarks], dtype=float).reshape(-1, 2)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "index", {lm.id: i for i, lm in enumerate(self.landmarks)})

    @property
    def carpet(self):
        """(xmin, xmax, ymin, ymax) of the walkable area, lines plus border."""
        hx = self.length / 2 + self.border
        hy = self.width / 2 + self.border
        return (-hx, hx, -hy, hy)

    def look_alikes(self, i: int) -> np.ndarray:
        """Indices of the landmarks an observation of landmark `i` may really be:
        just `i` for a unique landmark, every non-unique landmark of its kind otherwise."""
        lm = self.landmarks[i]
        if lm.unique:
            return np.array([i])
        return np.array([j for j, o in enumerate(self.landmarks) if o.kind == lm.kind and not o.unique])

    def to_dict(self) -> dict:
        """The same keys as the TOML file (used to inline a field in a log header)."""
        return {
            "name": self.name,
            "length": self.length,
            "width": self.width,
            "border": self.border,
            "landmarks": [
                {"id": lm.id, "kind": lm.kind, "x": lm.x, "y": lm.y, "height": lm.height, "unique": lm.unique,
                 **({"colors": list(lm.colors), "width": lm.width} if lm.colors else {}),
                 **({"base": lm.base} if lm.base else {})}
                for lm in self.landmarks
            ],
        }


def _require(table: dict, key: str, where: str):
    if key not in table:
        raise ConfigError(f"{where}: missing key '{key}'")
    return table[key]


def field_from_dict(data, where: str = "field") -> Field:
    """Validate a field given as a dict with the TOML file's keys."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    known = {"name", "length", "width", "border", "landmarks"}
    for key in data:
        if key not in known:
            raise ConfigError(f"{where}: unknown key '{key}'")
    name = _require(data, "name", where)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}: 'name' must be a non-empty string")
    length = check_number(_require(data, "length", where), f"{where}: length", positive=True)
    width = check_number(_require(data, "width", where), f"{where}: width", positive=True)
    border = check_number(data.get("border", 0.3), f"{where}: border", nonnegative=True)
    raw = _require(data, "landmarks", where)
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: 'landmarks' must be a non-empty array of tables")
    landmarks, seen = [], set()
    for k, lm in enumerate(raw):
        lw = f"{where}: landmarks[{k}]"
        if not isinstance(lm, dict):
            raise ConfigError(f"{lw}: expected a table")
        for key in lm:
            if key not in {"id", "kind", "x", "y", "height", "unique", "colors", "width", "base"}:
                raise ConfigError(f"{lw}: unknown key '{key}'")
        lid = _require(lm, "id", lw)
        if not is_landmark_id(lid):
            raise ConfigError(f"{lw}: 'id' must be a non-empty string or an integer")
        lw = f"{where}: landmark '{lid}'"
        if lid in seen:
            raise ConfigError(f"{lw}: duplicate id")
        seen.add(lid)
        kind = _require(lm, "kind", lw)
        if kind not in LANDMARK_KINDS:
            raise ConfigError(f"{lw}: kind must be one of {', '.join(LANDMARK_KINDS)}, got {kind!r}")
        unique = lm.get("unique", kind != "marker")
        if not isinstance(unique, bool):
            raise ConfigError(f"{lw}: 'unique' must be true or false")
        colors = lm.get("colors", [])
        if not isinstance(colors, list) or not all(isinstance(c, str) and c for c in colors) or len(colors) > 2:
            raise ConfigError(f"{lw}: 'colors' must be an array of one or two colour names")
        lm_width = check_number(lm.get("width", 0.0), f"{lw}: width", nonnegative=True)
        if colors and lm_width <= 0:
            raise ConfigError(f"{lw}: a landmark with colours needs a 'width' > 0 (m)")
        landmarks.append(
            Landmark(
                id=lid,
                kind=kind,
                x=check_number(_require(lm, "x", lw), f"{lw}: x"),
                y=check_number(_require(lm, "y", lw), f"{lw}: y"),
                height=check_number(_require(lm, "height", lw), f"{lw}: height", positive=True),
                unique=unique,
                colors=tuple(colors),
                width=lm_width,
                base=check_number(lm.get("base", 0.0), f"{lw}: base", nonnegative=True),
            )
        )
    return Field(name=name, length=length, width=width, border=border, landmarks=tuple(landmarks))


def load_field(name_or_path=None) -> Field:
    """Load a field by path, or by its shipped name (default: the paper's field)."""
    path = resolve("fields", DEFAULT_FIELD if name_or_path is None else name_or_path)
    return field_from_dict(read_toml(path), where=str(path))
