"""Robot safety states from the joint controller's readings, as RoboCup teams
handle them: a robot that has fallen sees the field sideways and walks
nowhere, so the filter pauses; a robot that was picked up is put down
somewhere else, so its particles are spread over the field when it lands.

Inputs, from `joints` records (when the controller reports them):
`acc_x`, `acc_y`, `acc_z` (m/s^2, body frame, z up) and the share of the
weight on each foot, `load_lf`, `load_rf`, `load_lh`, `load_rh` (0..1).
- fallen: gravity more than `fallen_tilt` rad off the body's z axis for
  `fallen_seconds`; upright again after `upright_seconds` within it;
- lifted: the feet carry less than `lifted_load` of the weight together for
  `lifted_seconds` while upright; put down once they carry more than
  `down_load` for `down_seconds`.
Without those readings, the other cue is odometry disagreeing with vision:
`lost` when a confident estimate's observations stop fitting (the
localizer's smoothed fit below `lost_fit`) for `lost_seconds`: the robot was
moved without its odometry knowing.

`update(t, joints)` and `vision(t, fit, confidence)` return an event
("fell", "got-up", "lifted", "put-down", "lost") or None. Times are the
records' own; a clock that jumps back restarts the timers.
"""

import math
from dataclasses import dataclass

LOADS = ("load_lf", "load_rf", "load_lh", "load_rh")


@dataclass(frozen=True)
class SafetyConfig:
    enabled: bool = True
    fallen_tilt: float = 1.0  # rad (57 deg) of gravity off the body's z axis
    fallen_seconds: float = 0.3
    upright_seconds: float = 1.0
    lifted_load: float = 0.2  # share of the weight on the feet together
    lifted_seconds: float = 0.3
    down_load: float = 0.6
    down_seconds: float = 0.5
    getup_heading_sigma: float = 0.5  # rad: heading spread added after getting up (a get-up turns the body)
    lost_fit: float = 0.2  # smoothed per-observation fit below which a confident estimate is contradicted
    lost_seconds: float = 2.0
    lost_confidence: float = 0.5  # an estimate this confident, then contradicted, means the robot was moved

    def validate(self):
        for name in ("fallen_tilt", "fallen_seconds", "upright_seconds", "lifted_seconds", "down_seconds",
                     "getup_heading_sigma", "lost_seconds"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("lifted_load", "down_load", "lost_fit", "lost_confidence"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1]")


STATES = ("ok", "fallen", "lifted")  # stats' `safety_state` is the index in this


class SafetyMonitor:
    def __init__(self, cfg=SafetyConfig()):
        self.cfg = cfg
        self.state = "ok"  # ok | fallen | lifted
        self.counts = {"falls": 0, "pickups": 0, "lost": 0}
        self._since = {}  # condition -> the time it became true
        self._last_t = None
        self._armed = False  # vision cue: a confident estimate to be contradicted

    @property
    def paused(self):
        """True while the filter should not use what the robot senses."""
        return self.state != "ok"

    def _held(self, name, cond, t, seconds):
        """Whether `cond` has held for `seconds` up to t."""
        if not cond:
            self._since.pop(name, None)
            return False
        start = self._since.setdefault(name, t)
        return t - start >= seconds

    def _clock(self, t):
        if self._last_t is not None and t < self._last_t:
            self._since.clear()  # the clock jumped back: durations restart
        self._last_t = t

    def update(self, t, joints):
        """One `joints` record's readings; an event or None."""
        c = self.cfg
        self._clock(t)
        acc = [joints.get(k) for k in ("acc_x", "acc_y", "acc_z")]
        tilt = None
        if all(isinstance(v, (int, float)) and math.isfinite(v) for v in acc):
            norm = math.sqrt(sum(v * v for v in acc))
            tilt = math.acos(max(-1.0, min(1.0, acc[2] / norm))) if norm > 1e-6 else None
        loads = [joints.get(k) for k in LOADS]
        weight = sum(loads) if all(isinstance(v, (int, float)) and math.isfinite(v) for v in loads) else None
        if self.state == "ok":
            if tilt is not None and self._held("tilted", tilt > c.fallen_tilt, t, c.fallen_seconds):
                return self._enter("fallen", "falls", "fell")
            upright = tilt is None or tilt <= c.fallen_tilt
            if weight is not None and upright and self._held("unloaded", weight < c.lifted_load, t, c.lifted_seconds):
                return self._enter("lifted", "pickups", "lifted")
        elif self.state == "fallen":
            if tilt is not None and self._held("upright", tilt <= c.fallen_tilt, t, c.upright_seconds):
                return self._leave("got-up")
        elif self.state == "lifted":
            if weight is not None and self._held("loaded", weight > c.down_load, t, c.down_seconds):
                return self._leave("put-down")
        return None

    def vision(self, t, fit, confidence):
        """After a camera frame: the localizer's smoothed fit and the estimate's
        confidence; "lost" once a confident estimate stays contradicted."""
        c = self.cfg
        self._clock(t)
        if self.state != "ok":
            return None
        if confidence >= c.lost_confidence and fit >= c.lost_fit:
            self._armed = True
        if self._armed and self._held("contradicted", fit < c.lost_fit, t, c.lost_seconds):
            self._armed = False
            self._since.pop("contradicted", None)
            self.counts["lost"] += 1
            return "lost"
        return None

    def _enter(self, state, counter, event):
        self.state = state
        self.counts[counter] += 1
        self._since.clear()
        return event

    def _leave(self, event):
        self.state = "ok"
        self._since.clear()
        self._armed = False
        return event
