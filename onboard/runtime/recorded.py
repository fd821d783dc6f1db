"""Run the localizer over a stream of log records (a recorded or simulated run).

Pure driving logic, no file output: `replay_records` yields one `ReplayStep`
per landmarks record, with the latest ground truth when the log has it;
`ScanLogReplay` does the same for a laser robot's log (one step per scan).
"""

from dataclasses import dataclass

from onboard.errors import ConfigError, LeggedMclError, LogError
from onboard.landmarks.field import field_from_dict, load_field
from onboard.landmarks.localizer import Localizer
from onboard.vision.detector import CameraReader


@dataclass(frozen=True)
class ReplayStep:
    t: float
    estimate: object  # onboard.filter.estimate.Estimate
    truth: tuple | None  # (x, y, theta) at or before t, or None


def field_from_header(header, where="header"):
    """The field a log was recorded on: an inline table is used as given, a name
    is looked up among the shipped fields."""
    f = header["field"]
    try:
        return field_from_dict(f, where=f"{where}: field") if isinstance(f, dict) else load_field(f)
    except ConfigError as e:
        raise LogError(f"{where}: {e}") from None


def _recorded_builders():
    """How each setting a runtime records in a log header is read back."""
    from onboard.landmarks.config import FilterConfig
    from onboard.laser.config import ScanFilterConfig
    from onboard.landmarks.distance_correction import calibration_from_dict
    from onboard.runtime.leg_odometry import LegGeometry
    from onboard.tomlconf import from_table

    return {"config": lambda v: from_table(FilterConfig, v, "config"),
            "calibration": lambda v: calibration_from_dict({"calibration": v}, "calibration"),
            "scan_config": lambda v: from_table(ScanFilterConfig, v, "scan_config"),
            "legs": lambda v: from_table(LegGeometry, v, "legs")}


def recorded(header, key):
    """A setting the runtime recorded in a log's header (`config`, `calibration`,
    `scan_config`, `legs`), or None when absent; a bad one is a LogError naming the key."""
    value = header.get(key)
    if value is None:
        return None
    try:
        return _recorded_builders()[key](value)
    except LeggedMclError as e:
        raise LogError(f"log header: {key}: {e}") from None


def recorded_seed(header):
    """The localizer seed a log's header records, or None."""
    seed = header.get("localizer_seed")
    return seed if isinstance(seed, int) and not isinstance(seed, bool) else None


def recorded_settings(header):
    """What a runtime-recorded header says the robot ran: `config` (FilterConfig),
    `calibration`, `scan_config` (ScanFilterConfig), `seed`; None for each it lacks."""
    settings = {key: recorded(header, key) for key in ("config", "calibration", "scan_config")}
    return dict(settings, seed=recorded_seed(header))


class LogReplay:
    """A fresh Localizer fed record by record: `feed(record)` returns a ReplayStep
    for each landmarks record, None for the others. The field is the header's
    unless one is given."""

    def __init__(self, header, cfg, calibration, seed, field=None, vision=None):
        self.field = field or field_from_header(header)
        self.localizer = Localizer(self.field, cfg, calibration, seed=seed)
        self.camera = CameraReader(self.field, vision)  # for logs of camera frames
        self.truth = None
        self.observations = []  # the last camera frame's

    def feed(self, rec):
        kind = rec["type"]
        if kind == "odometry":
            self.localizer.odometry(rec["t"], rec["dx"], rec["dy"], rec["dtheta"])
        elif kind in ("landmarks", "frame"):
            observations = self.camera.observations(rec) or []  # a malformed frame: a frame without sightings
            self.observations = observations
            return ReplayStep(rec["t"], self.localizer.landmarks(rec["t"], observations), self.truth)
        elif kind == "truth":
            self.truth = (rec["x"], rec["y"], rec["theta"])
        # other record types (joints, scans, disturbances...) are skipped
        return None

    def finish(self):
        """The end of the log: nothing is pending here (see ScanLogReplay.finish)."""
        return None


class ScanLogReplay:
    """A fresh ScanLocalizer fed record by record (a log whose header names a map):
    `feed(record)` returns a ReplayStep for each scan. The truth that follows a
    scan in a simulated log is the pose it was taken from, so the step is
    completed by the next record when that is its truth."""

    def __init__(self, grid, cfg, seed):
        from onboard.laser.scan_localizer import ScanLocalizer

        self.localizer = ScanLocalizer(grid, cfg, seed=seed)
        self.truth = None
        self.last_scan = None  # the last scan record fed
        self._pending = None  # the last scan's (t, estimate), until its truth is known

    def feed(self, rec):
        kind, out = rec["type"], None
        if kind == "truth":
            self.truth = (rec["x"], rec["y"], rec["theta"])
            if self._pending is not None and self._pending[0] == rec["t"]:
                out, self._pending = ReplayStep(*self._pending, self.truth), None
            return out
        if self._pending is not None:  # no truth for it at its time: the latest one
            out, self._pending = ReplayStep(*self._pending, self.truth), None
        if kind == "odometry":
            self.localizer.odometry(rec["t"], rec["dx"], rec["dy"], rec["dtheta"])
        elif kind == "scan":
            self.last_scan = rec
            try:
                self._pending = (rec["t"], self.localizer.scan(rec))
            except ValueError as e:
                raise LogError(f"scan at t={rec['t']:.3f}: {e}") from None
        return out

    def finish(self):
        """The last scan's step, if its truth never came."""
        out, self._pending = (ReplayStep(*self._pending, self.truth) if self._pending else None), None
        return out


def replay_records(records, cfg, calibration, seed, field=None):
    """Yield the ReplayStep of every landmarks record of `records` (header first)."""
    it = iter(records)
    replay = LogReplay(next(it), cfg, calibration, seed, field)
    for rec in it:
        step = replay.feed(rec)
        if step is not None:
            yield step
