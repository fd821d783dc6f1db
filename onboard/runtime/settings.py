"""What a run is: the settings that decide every estimate, and the one factory
that builds a localizer and its driver from them.

A runtime recording's header carries them whole (`settings_header`): the
effective robot config, the field inline (or the map's path and SHA-256), the
calibration and the colour table themselves, the seed. `settings_from_header`
reads them back, so that a replay is the robot's run; a log without them
(an older recording, a simulator's log) gets the defaults for what it lacks.
"""

import dataclasses
import math
from dataclasses import dataclass, field

from onboard import __version__
from onboard.errors import ConfigError, LeggedMclError, LogError
from onboard.landmarks.config import METRIC, apply_condition
from onboard.landmarks.distance_correction import IDENTITY, DistanceCorrection, calibration_from_dict
from onboard.landmarks.field import Field, field_from_dict, load_field
from onboard.runtime.config import ODOMETRY_SOURCES, RobotConfig
from onboard.runtime.odometry_calibration import IDENTITY_ODOMETRY, OdometryCalibration, odometry_from_dict
from onboard.tomlconf import from_table


@dataclass(frozen=True)
class RunSettings:
    """Everything a localizer's estimates depend on besides its input records.
    Exactly one of `field` (a legged robot localizing on landmarks) and `map`
    (a laser robot in an occupancy map) is set."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    seed: int = 0
    field: Field | None = None
    map: str | None = None  # the map YAML: a path or a shipped name
    map_sha256: str | None = None  # what the map was when recorded (None: not checked)
    calibration: DistanceCorrection = IDENTITY
    colour_table: bytes | None = None  # vision's colour table file; None: the simulator's
    odometry: OdometryCalibration = IDENTITY_ODOMETRY  # applied to every odometry increment
    notes: tuple = ()  # one-line notes on what was chosen for the user (e.g. no calibration: no distances)
    # where the robot starts: (x, y, theta, sigma_xy, sigma_theta) m and rad, a Gaussian cloud; None: anywhere
    initial_pose: tuple | None = None
    # what the source's distances are (its header's `distances`: "raw" or "metric"); None: as the robot config says
    distances: str | None = None

    @property
    def kind(self) -> str:
        """"landmarks" or "laser"."""
        return "laser" if self.map is not None else "landmarks"

    def particles(self) -> int:
        return self.robot.scan.particles if self.kind == "laser" else self.robot.filter.particles

    def filter_config(self):
        """The landmark filter's config as it runs: the robot's [filter], its distances what the
        source says they are (a log's `distances` describes its records, whatever robot replays them)."""
        f = self.robot.filter
        if self.distances is None or self.distances == f.sensor.distances:
            return f
        return dataclasses.replace(f, sensor=dataclasses.replace(f.sensor, distances=self.distances))


def plain(value):
    """A dataclass's dict as msgpack gives it back (tuples as lists), so a header
    in memory reads the same as one read from a log."""
    if dataclasses.is_dataclass(value):
        value = dataclasses.asdict(value)
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def settings_header(s: RunSettings) -> dict:
    """The header keys that let `settings_from_header` rebuild `s` exactly."""
    out = {"robot": plain(s.robot), "localizer_seed": s.seed, "package_version": __version__,
           "particles": s.particles(), "calibration": None if s.calibration.is_identity else s.calibration.to_dict(),
           "colour_table": s.colour_table,
           "odometry_calibration": None if s.odometry.is_identity else s.odometry.to_dict()}
    if s.notes:
        out["notes"] = list(s.notes)
    if s.initial_pose is not None:
        out["initial_pose"] = list(s.initial_pose)
    if s.kind == "laser":
        out.update(map=str(s.map), map_sha256=s.map_sha256)
    else:
        f = s.filter_config()
        out.update(field=s.field.to_dict(), condition=f.condition, distances=f.sensor.distances)
    return out


def field_from_header(header, where="header"):
    """The field a log was recorded on: an inline table is used as given, a name
    is looked up among the shipped fields."""
    f = header["field"]
    try:
        return field_from_dict(f, where=f"{where}: field") if isinstance(f, dict) else load_field(f)
    except ConfigError as e:
        raise LogError(f"{where}: {e}") from None


def _legacy_robot(header):
    """The robot config of a header written before `robot` was recorded whole:
    its `config`, `scan_config`, `odometry` and `legs` keys over the defaults."""
    from onboard.landmarks.config import FilterConfig
    from onboard.laser.config import ScanFilterConfig
    from onboard.runtime.leg_odometry import LegGeometry

    robot, changes = RobotConfig(), {}
    for key, name, cls in (("config", "filter", FilterConfig), ("scan_config", "scan", ScanFilterConfig),
                           ("legs", "legs", LegGeometry)):
        if isinstance(header.get(key), dict):
            changes[name] = from_table(cls, header[key], key)
    if header.get("odometry") in ODOMETRY_SOURCES:
        changes["runtime"] = dataclasses.replace(robot.runtime, odometry=header["odometry"])
    return dataclasses.replace(robot, **changes)


def settings_from_header(header, where="header") -> RunSettings:
    """The settings a log's header records; LogError naming the key for a bad one."""
    from onboard.vision.colour_table import colour_table_from_bytes

    key = "robot"
    try:
        robot = from_table(RobotConfig, header["robot"], "robot") if isinstance(header.get("robot"), dict) \
            else _legacy_robot(header)
        key = "calibration"
        cal = header.get("calibration")
        calibration = calibration_from_dict({"calibration": cal}, "calibration") if cal is not None else IDENTITY
        key = "colour_table"
        table = header.get("colour_table")
        if table is not None:
            if not isinstance(table, (bytes, bytearray)):
                raise ConfigError("must be the colour table file's bytes")
            colour_table_from_bytes(bytes(table), "colour_table")  # checked here, not at the first frame
        key = "odometry_calibration"
        odo = header.get(key)
        odometry = odometry_from_dict(odo, key) if odo is not None else IDENTITY_ODOMETRY
    except LeggedMclError as e:
        raise LogError(f"{where}: {key}: {e}") from None
    seed = header.get("localizer_seed")
    seed = seed if isinstance(seed, int) and not isinstance(seed, bool) else 0
    try:
        initial = parse_initial_pose(header["initial_pose"]) if header.get("initial_pose") is not None else None
    except ConfigError as e:
        raise LogError(f"{where}: initial_pose: {e}") from None
    return dataclasses.replace(RunSettings(robot=robot, seed=seed, calibration=calibration, colour_table=table,
                                           odometry=odometry, initial_pose=initial,
                                           distances=distances_of_header(header, where)), **world_of_header(header, where))


def distances_of_header(header, where="header"):
    """What a source's distances are, from its header's `distances` ("raw": vision's, corrected by
    the calibration; "metric": as measured), or None when it does not say; LogError for another value."""
    from onboard.landmarks.config import DISTANCES

    value = header.get("distances")
    if value is None:
        return None
    if value not in DISTANCES:
        raise LogError(f"{where}: distances must be one of {', '.join(DISTANCES)}, got {value!r}")
    return value


INITIAL_SIGMA = (0.2, 0.1)  # m, rad: an initial pose's default spread (as AMCL's initial_cov ~ 0.25 m, 0.26 rad)


def parse_initial_pose(value) -> tuple:
    """(x, y, theta, sigma_xy, sigma_theta) from "x,y,theta[,sxy,stheta]" or a list of 3 or 5
    numbers (m, rad); ConfigError naming what is wrong."""
    parts = value.split(",") if isinstance(value, str) else value
    try:
        nums = [float(v) for v in parts]
    except (TypeError, ValueError):
        raise ConfigError(f"an initial pose is x,y,theta[,sigma_xy,sigma_theta] (m, rad), got {value!r}") from None
    if len(nums) not in (3, 5) or not all(math.isfinite(v) for v in nums):
        raise ConfigError(f"an initial pose is 3 or 5 finite numbers x,y,theta[,sigma_xy,sigma_theta], got {value!r}")
    if len(nums) == 3:
        nums += INITIAL_SIGMA
    if nums[3] < 0 or nums[4] < 0 or abs(nums[0]) > 1e4 or abs(nums[1]) > 1e4:
        raise ConfigError(f"an initial pose's sigmas must be >= 0 and x, y within 10 km, got {value!r}")
    return tuple(nums)


def world_of_header(header, where="header", default_field=None) -> dict:
    """Where a source's header says the robot is: {"field": Field} for a legged
    robot, {"map": path, "map_sha256": digest or None} for a laser robot (its header
    names a map); `default_field` when it names neither (a joint controller's).
    The one place that tells the two apart."""
    if "map" in header:
        sha = header.get("map_sha256")
        return {"map": str(header["map"]), "map_sha256": sha if isinstance(sha, str) else None}
    if "field" in header or default_field is None:
        return {"field": field_from_header(header, where)}
    return {"field": default_field}


def with_overrides(s: RunSettings, robot=None, condition=None, calibration=None, seed=None, particles=None,
                   field=None, map=None, odometry=None, initial_pose=None) -> RunSettings:
    """`s` with what the user gave on the command line instead of what was recorded
    (None keeps the recorded value). A new map is not checked against the recorded digest."""
    robot = robot or s.robot
    if condition is not None:
        robot = dataclasses.replace(robot, filter=apply_condition(robot.filter, condition))
    if particles is not None:
        if particles < 1:
            raise ConfigError(f"--particles must be >= 1, got {particles}")
        if s.kind == "laser":
            robot = dataclasses.replace(robot, scan=dataclasses.replace(robot.scan, particles=particles))
        else:
            robot = dataclasses.replace(robot, filter=dataclasses.replace(robot.filter, particles=particles))
    out = dataclasses.replace(s, robot=robot)
    if calibration is not None:
        out = dataclasses.replace(out, calibration=calibration)
    if odometry is not None:
        out = dataclasses.replace(out, odometry=odometry)
    if seed is not None:
        out = dataclasses.replace(out, seed=seed)
    if field is not None and s.kind == "landmarks":
        out = dataclasses.replace(out, field=field)
    if map is not None:
        if s.kind != "laser":
            raise ConfigError(f"a map ({map}) is for a laser robot's log; this one is a legged robot's (field "
                              f"{s.field.name if s.field is not None else '?'}): give --field to change its field")
        out = dataclasses.replace(out, map=str(map), map_sha256=None, field=None)
    if initial_pose is not None:
        out = dataclasses.replace(out, initial_pose=parse_initial_pose(initial_pose))
    return out


UNCALIBRATED = ("no distance calibration: distance updates are off (bearings and landmark history only: "
                "uncorrected distances localize worse than no distances); fit one with `legged-mcl calib` and set "
                "[runtime] calibration")


def without_uncorrected_distances(s: RunSettings):
    """The best the filter can do with what it has: a config that wants corrected
    distances (distance_correction) but has no calibration gets no distance updates
    (condition `all` becomes `hst`), rather than raw ones (on a 300 s figure-8: 34.5 cm mean error with raw distances,
    12.1 cm without: docs/calibration.md). Metric distances need no calibration. The settings it returns carry the one-line note of what it chose
    (`notes`, said on the console and recorded in the header)."""
    if s.kind != "landmarks":
        return s
    f = s.filter_config()
    if f.sensor.distances == METRIC or not (f.distance_updates and f.distance_correction and s.calibration.is_identity):
        return s  # metric distances need no calibration
    robot = dataclasses.replace(s.robot, filter=dataclasses.replace(f, distance_updates=False, distance_correction=False))
    return dataclasses.replace(s, robot=robot, notes=(*s.notes, UNCALIBRATED))


def build_localizer(s: RunSettings):
    """The localizer the settings describe (onboard.filter.interface.Localizer)."""
    if s.kind == "laser":
        from onboard.laser.occupancy_map import load_map, map_digest
        from onboard.laser.scan_localizer import ScanLocalizer

        if not s.map:
            raise LogError("the log names no map (an imported log): give --map MAP.yaml "
                           "(`legged-mcl map from-log` builds one from a log with poses)")
        if s.map_sha256 is not None and map_digest(s.map) != s.map_sha256:
            raise LogError(f"{s.map}: the map has changed since the log was recorded (SHA-256 differs); "
                           "give --map to replay in it anyway")
        return ScanLocalizer(load_map(s.map), s.robot.scan, seed=s.seed)
    from onboard.landmarks.localizer import Localizer

    return Localizer(s.field, s.filter_config(), s.calibration, seed=s.seed)


def build_driver(s: RunSettings):
    """The driver (onboard.runtime.driver) of a localizer built from `s`, with
    vision for a legged robot's camera frames, leg odometry and the safety monitor as
    the robot config says."""
    from onboard.runtime.driver import Driver
    from onboard.runtime.leg_odometry import LegOdometry
    from onboard.runtime.safety import SafetyMonitor

    localizer = build_localizer(s)
    camera = None
    if s.kind == "landmarks":
        from onboard.vision.colour_table import colour_table_from_bytes
        from onboard.vision.detector import CameraReader, Vision, default_vision

        vision = Vision(s.field, colour_table_from_bytes(s.colour_table, "colour_table"), s.robot.camera,
                        s.robot.vision) if s.colour_table is not None else \
            default_vision(s.field, None, s.robot.camera, s.robot.vision)
        camera = CameraReader(s.field, vision)
    legs = LegOdometry(s.robot.legs) if s.robot.runtime.odometry == "legs" else None
    safety = SafetyMonitor(s.robot.safety) if s.robot.safety.enabled else None
    driver = Driver(localizer, field=s.field, camera=camera, leg_odometry=legs, safety=safety,
                    max_step=s.robot.runtime.max_odometry_step, max_turn=s.robot.runtime.max_odometry_turn,
                    odometry=s.odometry)
    if s.initial_pose is not None:
        driver.reset(s.initial_pose[:3], *s.initial_pose[3:])
    return driver


def landmark_settings(field, filter_cfg, calibration=IDENTITY, seed=0, safety=False) -> RunSettings:
    """Settings for the landmark filter alone on `field` (experiments, simulated
    logs, tests): the given [filter] config, the safety monitor off unless asked for."""
    robot = RobotConfig(filter=filter_cfg)
    if not safety:
        robot = dataclasses.replace(robot, safety=dataclasses.replace(robot.safety, enabled=False))
    return RunSettings(robot=robot, seed=seed, field=field, calibration=calibration)
