"""Odometry calibration: what the walk really does per what it reports.

A legged walk is off by 5-15 % and drifts in rotation: feet slip, a leg
pushes harder than its mirror. Four numbers describe it (fitted by `legged-mcl
calib odometry` from logs with truth, or measured with `calib odometry
collect`), and the driver applies them to every odometry increment (the walk
engine's or the one from leg joints) before the motion model sees it:

    dx' = forward_scale * dx                                     (m, robot frame)
    dy' = sideways_scale * dy
    dtheta' = turn_scale * dtheta + turn_per_metre * hypot(dx, dy)  (rad)

File (TOML): an [odometry] table with those four keys (a distance calibration
file may carry it beside its [calibration] table).
"""

import math
from dataclasses import dataclass

from onboard.errors import ConfigError
from onboard.tomlconf import from_table, read_toml

SCALE_LIMITS = (0.5, 2.0)  # a walk that does less than half or more than twice what it says is broken, not biased
COUPLING_LIMIT = 0.5  # rad per m


@dataclass(frozen=True)
class OdometryCalibration:
    forward_scale: float = 1.0  # true forward m per reported m
    sideways_scale: float = 1.0  # true sideways m per reported m
    turn_scale: float = 1.0  # true rad per reported rad
    turn_per_metre: float = 0.0  # rad of unreported turn (counter-clockwise positive) per m walked

    def validate(self):
        for name in ("forward_scale", "sideways_scale", "turn_scale"):
            v = getattr(self, name)
            if not SCALE_LIMITS[0] <= v <= SCALE_LIMITS[1]:
                raise ValueError(f"{name} must be in {SCALE_LIMITS[0]:g}..{SCALE_LIMITS[1]:g}, got {v:g}")
        if abs(self.turn_per_metre) > COUPLING_LIMIT:
            raise ValueError(f"turn_per_metre must be within +-{COUPLING_LIMIT:g} rad/m, got {self.turn_per_metre:g}")

    @property
    def is_identity(self) -> bool:
        return self == IDENTITY_ODOMETRY

    def apply(self, dx, dy, dtheta):
        """The corrected increment (m, m, rad) of a reported one."""
        return (self.forward_scale * dx, self.sideways_scale * dy,
                self.turn_scale * dtheta + self.turn_per_metre * math.hypot(dx, dy))

    def to_dict(self) -> dict:
        return {"forward_scale": self.forward_scale, "sideways_scale": self.sideways_scale,
                "turn_scale": self.turn_scale, "turn_per_metre": self.turn_per_metre}


IDENTITY_ODOMETRY = OdometryCalibration()


def odometry_from_dict(table, where) -> OdometryCalibration:
    """An [odometry] table, validated; ConfigError naming `where`."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [odometry] must be a table")
    return from_table(OdometryCalibration, table, f"{where}: [odometry]")


def load_odometry_calibration(path, required=True) -> OdometryCalibration:
    """The [odometry] table of a calibration file; identity when `path` is empty, or
    when the file has none and `required` is False (a distance-only calibration file)."""
    if not path:
        return IDENTITY_ODOMETRY
    data = read_toml(path)
    if "odometry" not in data:
        if required:
            raise ConfigError(f"{path}: no [odometry] table (legged-mcl calib odometry writes one)")
        return IDENTITY_ODOMETRY
    return odometry_from_dict(data["odometry"], str(path))
