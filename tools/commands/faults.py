"""Fault injection for soak tests: a backend wrapper that corrupts what a real
backend delivers, on a seeded random schedule.

Each fault kind fires at a mean rate (events per minute of loop time); when one
fires it changes this poll's records (or, for a stall or a clock jump, the
polls that follow). Kinds at the HAL's record level:

  frame-drop         this poll's camera records vanish
  camera-stall       no camera records for 1-3 s
  clock-jump         every later record's t moves by -30, -5, +5 or +60 s
  bad-odometry       an odometry increment becomes NaN, infinite or absurd (1e6 m)
  unknown-landmark   an observation names a landmark the field does not have
  bad-bearing        an observation's bearing becomes NaN, 1e6 rad or a string
  negative-distance  an observation's distance becomes negative
  garbage-record     a record that is not one: a string, a map without t, t a string
  hal-exception      poll() raises

and on the serial link (`SerialFaults`, with the fake controller): bit-flip,
byte-drop, link-loss (the cable pulled for 1-3 s), serial-flood (1-3 s of
valid frames 30 times faster than the protocol's rate). From outside the
process (`ExternalFaults`; tools/commands/attacks.py runs each attack in its
own process, so its memory is not the loop's), for 3 s each:

  stalled-subscriber   a telemetry subscriber that connects and never reads (20 s)
  subscription-flood   distinct subscriptions as fast as ZMQ takes them
  connection-flood     200 idle TCP connections and 40 subscribers at once
  camera-oversize      the zmq:// camera's publisher sends 2.8 MB frames, then good ones
  camera-multipart     ... 200-part messages of 1 MB parts, then good ones
  disk-full            the recording's writes fail with ENOSPC for 1-3 s
"""

import math
from dataclasses import dataclass, field

from hal.base import Backend

RECORD_FAULTS = ("frame-drop", "camera-stall", "clock-jump", "bad-odometry", "unknown-landmark", "bad-bearing",
                 "negative-distance", "garbage-record", "hal-exception")
SERIAL_FAULTS = ("bit-flip", "byte-drop", "link-loss", "serial-flood")
TELEMETRY_FAULTS = ("stalled-subscriber", "subscription-flood", "connection-flood")
CAMERA_FAULTS = ("camera-oversize", "camera-multipart")
RECORDING_FAULTS = ("disk-full",)
EXTERNAL_FAULTS = TELEMETRY_FAULTS + CAMERA_FAULTS + RECORDING_FAULTS
FAULTS = RECORD_FAULTS + SERIAL_FAULTS + EXTERNAL_FAULTS
DEFAULT_RATE = 6.0  # events per minute of loop time, each kind
CAMERA = ("landmarks", "frame")


def parse_spec(spec, serial=False):
    """`all`, or `kind[:rate],...` (rate in events per minute) -> {kind: rate}.
    Serial faults need the serial path; `all` includes them only then."""
    if spec.strip() == "all":
        kinds = RECORD_FAULTS + EXTERNAL_FAULTS + (SERIAL_FAULTS if serial else ())
        return {k: DEFAULT_RATE for k in kinds}
    out = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        kind, _, rate = part.partition(":")
        if kind not in FAULTS:
            raise ValueError(f"unknown fault '{kind}' (known: all, {', '.join(FAULTS)})")
        if kind in SERIAL_FAULTS and not serial:
            raise ValueError(f"fault '{kind}' needs the serial link (--serial)")
        try:
            r = float(rate) if rate else DEFAULT_RATE
        except ValueError:
            raise ValueError(f"fault '{kind}': rate must be a number of events per minute, got '{rate}'") from None
        if not (r >= 0 and math.isfinite(r)):
            raise ValueError(f"fault '{kind}': rate must be >= 0")
        out[kind] = r
    return out


@dataclass
class FaultLog:
    events: list = field(default_factory=list)  # (loop time s, kind)
    spans: list = field(default_factory=list)  # (start, end loop time s, kind): the serial link's cuts and floods

    def counts(self):
        out = {}
        for _, k in self.events:
            out[k] = out.get(k, 0) + 1
        return out


class FaultyBackend(Backend):
    """`inner` with record-level faults; `tick(now)` is called once per cycle by
    the soak with the loop time, and decides which faults fire."""

    def __init__(self, inner, rates, rng, log, rate_hz):
        self.inner, self.rng, self.log = inner, rng, log
        self.p = {k: r / 60.0 / rate_hz for k, r in rates.items() if k in RECORD_FAULTS}  # per cycle
        self.now = 0.0
        self.firing = set()
        self.offset = 0.0  # clock jumps so far
        self.stall_until = -1.0

    header = property(lambda self: self.inner.header)
    finished = property(lambda self: self.inner.finished)
    warning = property(lambda self: self.inner.warning)

    def tick(self, now):
        self.now = now
        self.firing = {k for k, p in self.p.items() if self.rng.random() < p}
        for k in self.firing:
            self.log.events.append((now, k))
        if "camera-stall" in self.firing:
            self.stall_until = now + float(self.rng.uniform(1.0, 3.0))
        if "clock-jump" in self.firing:
            self.offset += float(self.rng.choice([-30.0, -5.0, 5.0, 60.0]))

    def poll(self):
        records = self.inner.poll()
        f = self.firing
        if "hal-exception" in f:
            raise RuntimeError("injected: device error")
        out = []
        for rec in records:
            rec = dict(rec)
            if self.offset and isinstance(rec.get("t"), (int, float)):
                rec["t"] = rec["t"] + self.offset
            if rec.get("type") in CAMERA and ("frame-drop" in f or self.now < self.stall_until):
                continue
            if rec.get("type") == "odometry" and "bad-odometry" in f:
                rec[str(self.rng.choice(["dx", "dy", "dtheta"]))] = float(self.rng.choice([math.nan, math.inf, 1e6]))
            if rec.get("type") == "landmarks" and rec.get("observations"):
                rec["observations"] = self._corrupt_observations(rec["observations"], f)
            out.append(rec)
        if "garbage-record" in f:
            out.append([lambda: "not a record", lambda: {"type": "odometry", "dx": 0.1},
                        lambda: {"type": "landmarks", "t": "soon", "observations": []}][int(self.rng.integers(3))]())
        return out

    def _corrupt_observations(self, observations, f):
        obs = [dict(o) for o in observations]
        k = int(self.rng.integers(len(obs)))
        if "unknown-landmark" in f:
            obs[k]["landmark"] = str(self.rng.choice(["ghost-17", "beacon-green-green"])) if self.rng.random() < 0.5 else 999
        if "bad-bearing" in f:
            obs[k]["bearing"] = [math.nan, 1e6, "left"][int(self.rng.integers(3))]
        if "negative-distance" in f:
            obs[k]["distance"] = -abs(float(obs[k].get("distance") or 1.0)) - 0.1
        return obs

    def walk(self, vx, vy, vtheta):
        self.inner.walk(vx, vy, vtheta)

    def head(self, pan, tilt=0.0):
        self.inner.head(pan, tilt)

    def status(self):
        return self.inner.status()

    def close(self):
        self.inner.close()


class SerialFaults:
    """Serial-link faults through the fake controller: `tick(now)` fires them."""

    def __init__(self, controller, rates, rng, log, rate_hz):
        self.fake, self.rng, self.log = controller, rng, log
        self.p = {k: r / 60.0 / rate_hz for k, r in rates.items() if k in SERIAL_FAULTS}
        self.restore_at = None

    def tick(self, now):
        if self.restore_at is not None and now >= self.restore_at:
            self.fake.restore()
            self.restore_at = None
        for k, p in self.p.items():
            if self.rng.random() >= p:
                continue
            if k == "link-loss":
                if self.restore_at is not None:
                    continue  # already unplugged
                self.fake.yank()
                self.restore_at = now + float(self.rng.uniform(1.0, 3.0))
                self.log.spans.append((now, self.restore_at, k))
            elif k == "serial-flood":
                seconds = float(self.rng.uniform(1.0, 3.0))
                self.fake.flood(seconds)
                self.log.spans.append((now, now + seconds, k))
            else:
                self.fake.inject(k)
            self.log.events.append((now, k))

    def close(self):
        if self.restore_at is not None:
            self.fake.restore()


ATTACK_SECONDS = 3.0  # each external attack's length
STALLED_SECONDS = 20.0  # how long a stalled subscriber stays connected


class DiskFull:
    """A LogWriter whose writes fail with ENOSPC while `full` (the disk-full fault)."""

    def __init__(self, writer):
        import os

        self.full, self._write, self.writer = False, os.write, writer
        writer._os_write = self

    def __call__(self, fd, data):
        import errno
        import os

        if self.full:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._write(fd, data)


class ExternalFaults:
    """Faults from outside the loop, fired by `tick(now, runtime)` (loop time s): attack
    processes against telemetry (stalled subscribers among them) and the zmq://
    camera (`camera_endpoint`, where the attacker binds), and a full disk under the recording.
    One of a kind at a time (one camera publisher at a time), but stalled
    subscribers pile up (more than telemetry admits); nothing here waits."""

    def __init__(self, rates, rng, log, rate_hz, camera_endpoint=None):
        self.rng, self.log, self.camera_endpoint = rng, log, camera_endpoint
        self.p = {k: r / 60.0 / rate_hz for k, r in rates.items() if k in EXTERNAL_FAULTS}
        self.running = []  # (kind, process, socket or DiskFull, until in loop time)
        self.disk = None

    def _busy(self, kind):
        kinds = CAMERA_FAULTS if kind in CAMERA_FAULTS else (kind,)
        return kind != "stalled-subscriber" and any(k in kinds for k, _, _ in self.running)

    def tick(self, now, rt):
        for entry in list(self.running):
            kind, what, until = entry
            if now >= until and self._end(kind, what):
                self.running.remove(entry)
        for kind, p in self.p.items():
            if self.rng.random() >= p or self._busy(kind):
                continue
            started = self._start(kind, rt)
            if started is not None:
                seconds = (STALLED_SECONDS if kind == "stalled-subscriber" else
                           float(self.rng.uniform(1.0, 3.0)) if kind == "disk-full" else ATTACK_SECONDS)
                self.running.append((kind, started, now + seconds))
                self.log.events.append((now, kind))

    def _start(self, kind, rt):
        from tools.commands.attacks import launch

        if kind == "disk-full":
            if rt.recorder is None or rt.recorder.writer is None:
                return None
            if self.disk is None or self.disk.writer is not rt.recorder.writer:
                self.disk = DiskFull(rt.recorder.writer)
            self.disk.full = True
            return self.disk
        if kind in CAMERA_FAULTS:
            return launch(kind, self.camera_endpoint, ATTACK_SECONDS, rate=2.0) if self.camera_endpoint else None
        if rt.telemetry is None:
            return None
        port = rt.telemetry.endpoint.rsplit(":", 1)[1]
        seconds = STALLED_SECONDS if kind == "stalled-subscriber" else ATTACK_SECONDS
        return launch(kind, f"tcp://127.0.0.2:0;127.0.0.1:{port}", seconds)  # from "another machine"

    def _end(self, kind, what):
        """End a fault; False while an attack process is still running (never waited for)."""
        if kind == "disk-full":
            what.full = False
        elif what.poll() is None:
            return False
        return True

    def close(self):
        for kind, what, _ in self.running:
            if kind != "disk-full":
                what.kill()
                what.wait()
            else:
                self._end(kind, what)
        self.running = []
