"""`replay://path/to.log?speed=0`: a recorded log played back as a backend.

Hardware-in-loop replay: the loop consumes the log's records in its own time
base (the recorded `t`s). `speed=0` (default) delivers one camera frame per
`poll()` (the records up to and including the next `landmarks` or `frame`
record), as
fast as the loop runs; `speed=1` delivers the records whose recorded time has
come on the wall clock (x speed). Commands are ignored: a log cannot be
steered. Every complete valid record is delivered (onboard.logs.log_format.LogReader:
bad records skipped and counted, a cut ends it); once finished, `warning`
says what was damaged, for the loop to print once.

`loop=K` plays the log K times over, each pass's times shifted on by the
log's span and one frame's interval, so the clock keeps running (the robot
jumps back to the first pose: a kidnap, once a pass): a fixed input for a
long run, whose passes after the first all see the same records.
"""

import time

from hal.base import Backend
from onboard.errors import HalError
from onboard.logs.log_format import LogReader
from onboard.logs.records import SENSOR_RECORDS



class ReplayBackend(Backend):
    replays_a_log = True
    validated = True  # the log's reader checked every record it delivers
    def __init__(self, path, speed=0.0, clock=time.monotonic, loop=1):
        self.path, self.speed, self.clock, self.loop = path, speed, clock, loop
        self._log = LogReader(path)  # the header is validated first: a bad file fails here
        self._records = iter(self._log)
        self.header = self._log.header
        self._pending = None  # a record read ahead but not yet due
        self._start = None
        self.delivered = 0
        self._pass, self._offset = 1, 0.0  # the pass being played, and the time added to its records
        self._first_t = self._last_t = None
        self._sensor_records = 0

    @classmethod
    def from_url(cls, params, **_):
        path = params.device("replay://path/to.log")
        speed = params.get("speed", float, 0.0)
        if speed < 0:
            raise HalError(f"{params.url}: 'speed' must be >= 0")
        loop = params.get("loop", int, 1)
        if not 1 <= loop <= 1_000_000:
            raise HalError(f"{params.url}: 'loop' must be in 1..1000000")
        params.done()
        return cls(path, speed, loop=loop)

    def _next(self):
        if self._pending is not None:
            rec, self._pending = self._pending, None
            return rec
        if self.finished:
            return None
        try:
            rec = next(self._records)
        except StopIteration:
            if self._pass < self.loop and self._sensor_records > 1:
                return self._next_pass()
            self.finished = True
            self.warning = self._log.warning
            return None
        if self._pass == 1:
            self._first_t = rec["t"] if self._first_t is None else self._first_t
            self._last_t = rec["t"]
            self._sensor_records += rec["type"] in SENSOR_RECORDS
        return dict(rec, t=rec["t"] + self._offset) if self._offset else rec

    def _next_pass(self):
        """The log again from its first record, its times after the last pass's."""
        span = self._last_t - self._first_t
        self._offset += span + span / (self._sensor_records - 1)  # one frame's interval between passes
        self._pass += 1
        self._log = LogReader(self.path)
        self._records = iter(self._log)
        return self._next()

    def poll(self):
        out = []
        if self.speed > 0:
            now = self.clock()
            if self._start is None:
                self._start = now
            due = (now - self._start) * self.speed
            for rec in iter(self._next, None):
                if rec["t"] > due:
                    self._pending = rec
                    break
                out.append(rec)
        else:
            for rec in iter(self._next, None):
                out.append(rec)
                if rec["type"] in SENSOR_RECORDS:  # one camera frame or scan per poll
                    break
        self.delivered += len(out)
        return out

    def status(self):
        return {"replayed_records": self.delivered, "replay_finished": int(self.finished),
                "replay_skipped": self._log.skipped, "replay_pass": self._pass}
