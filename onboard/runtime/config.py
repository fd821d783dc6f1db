"""The robot's configuration: one TOML file per robot (`ers7`, shipped in
onboard/data/configs/), its tables the packages' own dataclasses
([filter] landmarks, [scan] laser, [behaviour], [legs], [camera], [safety])
and the loop's [runtime]; validated on load.
"""

import math
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from onboard.behaviour.behaviour import BehaviourConfig
from onboard.errors import ConfigError
from onboard.resources import resolve
from onboard.landmarks.config import FilterConfig
from onboard.laser.config import ScanFilterConfig, ScannerSpec
from onboard.runtime.leg_odometry import LegGeometry
from onboard.runtime.safety import SafetyConfig
from onboard.runtime.telemetry import FRAMINGS
from onboard.tomlconf import check_positive, from_table, read_toml
from onboard.vision.camera import CameraModel
from onboard.vision.config import VisionConfig


TASKS = ("scan", "figure-8", "points", "patrol")  # what the runtime's behaviour does (onboard.behaviour.behaviour.make_task)
ODOMETRY_SOURCES = ("walk-engine", "legs")  # odometry records from the HAL, or computed from joint angles


@dataclass(frozen=True)
class RuntimeConfig:
    """The on-board loop ([runtime] table). URLs choose HAL backends (hal.registry);
    an empty `telemetry` endpoint disables telemetry; `calibration` is a
    calibration TOML path ("" for none); `field` a shipped field name or TOML."""

    rate: float = 30.0  # Hz: the camera's frame rate
    hal: str = "sim://"
    telemetry: str = "tcp://127.0.0.1:5556"  # this machine only; a robot watched from a laptop names its address
    field: str = "paper"
    calibration: str = ""
    odometry_calibration: str = ""  # a TOML with an [odometry] table; "": the calibration file's, if it has one
    task: str = "scan"
    particles_rate: float = 5.0  # Hz of `particles` telemetry
    particles_count: int = 100  # particles per `particles` message (evenly strided)
    stats_rate: float = 1.0  # Hz of `stats` telemetry
    static_every: float = 5.0  # s between re-publications of `static` (late joiners)
    record_queue: int = 4096  # records the recorder may hold before it drops
    realtime_priority: int = 0  # SCHED_FIFO priority 1..99; 0 leaves the scheduler alone
    cpu_affinity: tuple[int, ...] = ()  # CPUs to pin the loop to; empty: any
    odometry: str = "walk-engine"  # or "legs": computed from leg joint angles ([legs] geometry)
    colour_table: str = ""  # vision's colour table file (calib colors); "": the simulator's, onboard/data/configs/colours-sim.msgpack
    thumbnail_rate: float = 1.0  # Hz of `thumbnail` telemetry (segmented frame, downsampled) when vision runs
    control: str = ""  # the control channel's endpoint (e.g. tcp://*:5557); "": closed (onboard/runtime/control.py)
    control_secret_key: str = ""  # the robot's CURVE secret key file (legged-mcl keys)
    control_clients: str = ""  # a directory of the client public keys it accepts
    telemetry_max_subscribers: int = 8  # connections telemetry admits at once (each one costs a file descriptor)
    telemetry_secret_key: str = ""  # with telemetry_clients: CURVE on telemetry (the robot's .key_secret)
    telemetry_clients: str = ""  # a directory of the client public keys telemetry admits
    telemetry_framing: str = "two-part"  # [topic, payload] (time in it), or "three-part": [topic, payload, time]
    recordings: str = "recordings"  # where control-channel recordings go (record_start names a file in it)
    sensor_silence: float = 2.0  # s without a camera frame or scan before the loop reports the sensor silent
    max_odometry_step: float = 1.0  # m: the most one walk-engine odometry record may move (beyond: damage, not a step)
    max_odometry_turn: float = 3.141592653589793  # rad: the most one odometry record may turn
    camera: str = ""  # a separate camera backend URL (v4l2:///dev/video0, zmq://host:5557); "": the hal's own
    scanner: str = ""  # a separate range scanner URL (sicks300:///dev/ttyUSB1); "": none
    record_runs: bool = False  # every start records to recordings/run-<UTC time>.log (a service's black box)
    particle_snapshots: float = 1.0  # s between a recording's `particles` snapshots (what a replay on other arithmetic re-synchronizes from); 0: none
    recordings_budget_mb: float = 1024.0  # MB the recordings directory may hold; beyond, the oldest finished go; 0: no limit
    watchdog: float = 2.0  # s: systemd's WatchdogSec in the unit `deploy install` writes (the loop pings at half)
    nice: int = 0  # the service's nice level (-20..19), written into its unit
    cycle_budget: float = 0.25  # share of the frame period the whole cycle may take (`deploy check`; the rest: walk, behaviour)

    def validate(self):
        check_positive(self, "rate", "particles_rate", "stats_rate", "static_every", "thumbnail_rate",
                       "max_odometry_step", "max_odometry_turn", "sensor_silence")
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {', '.join(TASKS)}, got '{self.task}'")
        if self.particles_count < 1 or self.record_queue < 1:
            raise ValueError("particles_count and record_queue must be >= 1")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError("realtime_priority must be in 0..99")
        if self.control and not (self.control_secret_key and self.control_clients):
            raise ValueError("control needs control_secret_key and control_clients (CURVE keys: legged-mcl keys)")
        if bool(self.telemetry_secret_key) != bool(self.telemetry_clients):
            raise ValueError("telemetry CURVE needs both telemetry_secret_key and telemetry_clients")
        if self.telemetry_max_subscribers < 1:
            raise ValueError("telemetry_max_subscribers must be >= 1")
        if self.telemetry_framing not in FRAMINGS:
            raise ValueError(f"telemetry_framing must be one of {', '.join(FRAMINGS)}, got '{self.telemetry_framing}'")
        if self.recordings_budget_mb < 0 or not self.recordings:
            raise ValueError("recordings must name a directory and recordings_budget_mb be >= 0")
        check_positive(self, "watchdog")
        if not (self.particle_snapshots >= 0 and math.isfinite(self.particle_snapshots)):
            raise ValueError(f"particle_snapshots must be >= 0 s (0: none), got {self.particle_snapshots}")
        if not -20 <= self.nice <= 19:
            raise ValueError(f"nice must be in -20..19, got {self.nice}")
        if not 0 < self.cycle_budget <= 1:
            raise ValueError(f"cycle_budget must be in (0, 1], got {self.cycle_budget}")
        if self.odometry not in ODOMETRY_SOURCES:
            raise ValueError(f"odometry must be one of {', '.join(ODOMETRY_SOURCES)}, got '{self.odometry}'")


@dataclass(frozen=True)
class RobotConfig:
    """One robot's TOML file: [filter], [runtime], [behaviour], [legs], [camera], [vision], [scan], [scanner] and
    [safety] tables."""

    filter: FilterConfig = field(default_factory=FilterConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    behaviour: BehaviourConfig = field(default_factory=BehaviourConfig)
    legs: LegGeometry = field(default_factory=LegGeometry)
    camera: CameraModel = field(default_factory=CameraModel)
    vision: VisionConfig = field(default_factory=VisionConfig)  # what vision accepts as a landmark
    scan: ScanFilterConfig = field(default_factory=ScanFilterConfig)  # laser localization in a map
    scanner: ScannerSpec = field(default_factory=ScannerSpec)  # the range scanner (what a simulator simulates)
    safety: SafetyConfig = field(default_factory=SafetyConfig)  # fallen / picked-up states (onboard/runtime/safety.py)


RECORD_TABLES = ("statistics", "provenance")  # what a fitted fragment (calib noise) says of itself: read by people


def load_robot_config(path=None) -> RobotConfig:
    """Load a robot config TOML (every table and key optional); None gives the defaults."""
    if path is None:
        return RobotConfig()
    path = resolve("configs", path)
    data = read_toml(path)
    known = [f.name for f in dataclasses.fields(RobotConfig)]
    for key in data:
        if key not in known + list(RECORD_TABLES) or not isinstance(data[key], dict):
            raise ConfigError(f"{path}: unknown table '{key}' (known: {', '.join(known)})")
    robot = from_table(RobotConfig, {k: v for k, v in data.items() if k not in RECORD_TABLES}, str(path))
    return dataclasses.replace(robot, runtime=files_beside(robot.runtime, Path(path).parent))


INPUT_FILES = ("calibration", "odometry_calibration", "colour_table", "control_secret_key", "control_clients", "telemetry_secret_key",
               "telemetry_clients")  # [runtime] keys naming files the runtime reads (and `field`, when a path)


def files_beside(rt: RuntimeConfig, folder: Path) -> RuntimeConfig:
    """`rt` with the relative paths of the files it reads taken from `folder` (the
    robot TOML's own), as a map's YAML names its image: a robot's folder moves whole.
    `recordings`, an output, stays relative to the working directory."""
    def beside(value):
        return str(folder / value) if value and not Path(value).is_absolute() else value

    changes = {k: beside(getattr(rt, k)) for k in INPUT_FILES}
    if rt.field.endswith(".toml") or "/" in rt.field:  # a path, not a shipped field's name
        changes["field"] = beside(rt.field)
    return dataclasses.replace(rt, **changes)


def load_config(path=None) -> FilterConfig:
    """The [filter] part of a robot config TOML (defaults when None)."""
    return load_robot_config(path).filter
