"""`serial:///dev/ttyUSB0?baud=115200`: a joint controller over a serial line,
speaking the protocol of docs/serial-protocol.md (framing in `serial_protocol`).

Never blocks the loop: reads take what the port has (timeout 0), writes are
non-blocking and a command that does not fit is dropped and counted (one that
fitted in part is ended by a delimiter before the next frame, so the controller
drops it alone). Bad frames are counted and skipped (the reader resynchronises
at the next 0x00).
When the port fails (unplugged, controller reset) the backend closes it and
tries again with exponential backoff (0.1 s doubling to 2 s) on later polls,
while the loop and the filter run on; outages are counted and timed.

Parameters: `baud` (int, 115200), `timeout` (s without any good frame before
the link is reported dead, default 1.0).

A controller gone wrong (or a hostile one) can send valid frames faster than
the loop can use them. Each poll therefore reads at most POLL_BYTES bytes and
POLL_SECONDS of decoding (the rest waits in the port's buffer, so the sender
is throttled by the OS), and when one poll holds more than FLOOD records of a
kind only the newest goes on: the latest observations, joints and truth, and
the poll's odometry composed into one increment. What was set aside is counted
(`serial_superseded`). At the normal one record of a kind per cycle, or two
after a late cycle, nothing changes.
"""

import math
import os
import time

import serial

from hal.devices import serial_protocol as sp
from hal.base import Backend
from onboard.errors import HalError, LogError
from onboard.filter.motion_model import compose
from onboard.logs.log_format import LOG_VERSION, validate_record

BACKOFF_START, BACKOFF_MAX = 0.1, 2.0  # s between reconnection attempts
READ_CHUNK = 4096  # bytes per read call
POLL_BYTES = 64 * 1024  # bytes one poll reads at most (1 Mbaud carries 3.3 kB per 30 Hz cycle)
POLL_SECONDS = 0.003  # s of reading and decoding one poll may take
FLOOD = 3  # more records of one kind in one poll than this: only the newest goes on

_RECORD_TYPES = {sp.ODOMETRY: "odometry", sp.JOINT_STATE: "joints", sp.OBSERVATIONS: "landmarks", sp.TRUTH: "truth"}


class SerialBackend(Backend):
    def __init__(self, port, baud=115200, timeout=1.0, clock=time.monotonic, field="paper"):
        self.port_name, self.baud, self.timeout, self.clock = port, baud, timeout, clock
        self.header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": "robot", "field": field,
                       "port": port, "baud": baud}
        self.reader = sp.FrameReader()
        self.seq = 0
        self.port = None
        self.reconnects = 0
        self.outages = 0
        self.outage_seconds = 0.0
        self.dropped_commands = 0  # commands the open port could not take at once
        self.commands_while_down = 0  # commands not sent while the link was down (2 per cycle of an outage)
        self.bad_records = 0
        self.superseded = 0  # records set aside in a flood (see the module's docstring)
        self._down_since = None
        self._backoff = BACKOFF_START
        self._next_attempt = 0.0
        self._last_frame = clock()
        self._open(first=True)

    @classmethod
    def from_url(cls, params, field=None, **_):
        port, baud, timeout = cls.port_parameters(params, 115200)
        return cls(port, baud, timeout, field=field.name if field is not None else "paper")

    @staticmethod
    def port_parameters(params, default_baud):
        """(device, baud, timeout) of a serial-device URL, checked (and params.done())."""
        port = params.device(f"{params.scheme}:///dev/ttyUSB0")
        baud = params.get("baud", int, default_baud)
        timeout = params.get("timeout", float, 1.0)
        if baud <= 0 or timeout <= 0:
            raise HalError(f"{params.url}: 'baud' and 'timeout' must be > 0")
        params.done()
        return port, baud, timeout

    # -- link management --------------------------------------------------------
    def _open(self, first=False):
        try:
            # exclusive: a second process on one controller (a `deploy check` beside the service) would
            # split its frames between the two; the lock makes the second one fail to open instead
            self.port = serial.Serial(self.port_name, self.baud, timeout=0, write_timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as e:
            if first:
                busy = " (another process has it open: is the service running?)" if "lock" in str(e) else ""
                raise HalError(f"{self.port_name}: cannot open: {e}{busy}") from None
            self._schedule_retry()
            return
        if self._down_since is not None:
            self.outage_seconds += self.clock() - self._down_since
            self._down_since = None
            self.reconnects += 1
        self._backoff = BACKOFF_START
        self._cut_partial = False  # the last command was written in part (the output buffer filled)
        self.reader.resync()
        self._last_frame = self.clock()

    def _lost(self):
        """The port failed: close it, start an outage, retry later."""
        try:
            self.port.close()
        except (serial.SerialException, OSError):
            pass
        self.port = None
        self.outages += 1
        self._down_since = self.clock()
        self._backoff = BACKOFF_START
        self._schedule_retry()

    def _schedule_retry(self):
        self._next_attempt = self.clock() + self._backoff
        self._backoff = min(2 * self._backoff, BACKOFF_MAX)

    # -- Backend ----------------------------------------------------------------
    def poll(self):
        if self.port is None:
            if self.clock() < self._next_attempt:
                return []
            self._open()
            if self.port is None:
                return []
        out, read, deadline = [], 0, time.perf_counter() + POLL_SECONDS
        try:
            while read < POLL_BYTES and time.perf_counter() < deadline:
                chunk = self.port.read(READ_CHUNK)
                if not chunk:
                    break
                read += len(chunk)
                out += self._decode(chunk)
        except (serial.SerialException, OSError):
            self._lost()
        return self._newest(out)

    def _newest(self, records):
        """The poll's records, thinned to the newest of each kind where a kind floods."""
        counts = {}
        for rec in records:
            counts[rec["type"]] = counts.get(rec["type"], 0) + 1
        flooded = {kind for kind, n in counts.items() if n > FLOOD}
        if not flooded:
            return records
        self.superseded += sum(counts[kind] - 1 for kind in flooded)
        odometry = [r for r in records if r["type"] == "odometry"] if "odometry" in flooded else []
        last = {rec["type"]: k for k, rec in enumerate(records)}
        out = [rec for k, rec in enumerate(records) if rec["type"] not in flooded or last[rec["type"]] == k]
        return [merged_odometry(odometry) if rec["type"] == "odometry" and odometry else rec for rec in out]

    def _decode(self, chunk):
        """Records from a chunk of the byte stream (the protocol's part; subclasses
        for other devices replace it and `reader`)."""
        out = []
        for msg_type, _, payload in self.reader.feed(chunk):
            rec = self._record(msg_type, payload)
            if rec is not None:
                out.append(rec)
        return out

    def _record(self, msg_type, payload):
        self._last_frame = self.clock()
        kind = _RECORD_TYPES.get(msg_type)
        if kind is None:  # heartbeat, or a command echoed back: nothing for the filter
            return None
        rec = dict(payload, type=kind)
        try:
            return validate_record(rec, index=1)
        except LogError:
            self.bad_records += 1
            return None

    def _send(self, msg_type, payload):
        if self.port is None:
            self.commands_while_down += 1  # the link is down: nothing to send them on
            return
        frame = sp.encode_frame(msg_type, self.seq, payload)
        self.seq = (self.seq + 1) & 0xFF
        if self._cut_partial:  # the last frame went out in part: a delimiter ends it before this one
            frame = sp.DELIMITER + frame
        try:
            # os.write, not pyserial's write: with write_timeout=0 that retries a full output
            # buffer (EAGAIN) in a loop, and a controller that stops reading would hang the loop
            sent = os.write(self.port.fileno(), frame)
        except BlockingIOError:
            sent = 0
        except (serial.SerialException, OSError):
            self.dropped_commands += 1
            self._lost()
            return
        if sent < len(frame):
            self.dropped_commands += 1
        self._cut_partial = 0 < sent < len(frame) or (self._cut_partial and sent == 0)

    def walk(self, vx, vy, vtheta):
        self._send(sp.WALK_COMMAND, {"vx": float(vx), "vy": float(vy), "vtheta": float(vtheta)})

    def head(self, pan, tilt=0.0):
        self._send(sp.HEAD_COMMAND, {"pan": float(pan), "tilt": float(tilt)})

    def status(self):
        now = self.clock()
        down = self.outage_seconds + (now - self._down_since if self._down_since is not None else 0.0)
        return {
            **{f"serial_{k}": v for k, v in self.reader.counters.as_dict().items()},
            "serial_bad_records": self.bad_records,
            "serial_link_alive": int(self.port is not None and now - self._last_frame < self.timeout),
            "serial_outages": self.outages,
            "serial_reconnects": self.reconnects,
            "serial_outage_seconds": round(down, 3),
            "serial_dropped_commands": self.dropped_commands,
            "serial_commands_while_down": self.commands_while_down,
            "serial_superseded": self.superseded,
        }

    def close(self):
        if self.port is not None:
            try:
                self.port.close()
            except (serial.SerialException, OSError):
                pass
            self.port = None


def merged_odometry(records):
    """One odometry record for a run of them: their increments composed (eq. 1's
    deterministic part), written as the one mid-point-heading step that ends at
    the same pose; the time is the last record's."""
    x = y = theta = 0.0
    for r in records:
        x, y, theta = compose(x, y, theta, r["dx"], r["dy"], r["dtheta"], wrap=lambda a: a)
    c, s = math.cos(theta / 2), math.sin(theta / 2)
    return {"type": "odometry", "t": records[-1]["t"], "dx": float(c * x + s * y), "dy": float(-s * x + c * y),
            "dtheta": float(theta)}
