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
"""

import time

from hal.base import Backend
from onboard.errors import HalError
from onboard.logs.log_format import LogReader
from onboard.logs.records import SENSOR_RECORDS



class ReplayBackend(Backend):
    replays_a_log = True
    def __init__(self, path, speed=0.0, clock=time.monotonic):
        self.path, self.speed, self.clock = path, speed, clock
        self._log = LogReader(path)  # the header is validated first: a bad file fails here
        self._records = iter(self._log)
        self.header = self._log.header
        self._pending = None  # a record read ahead but not yet due
        self._start = None
        self.delivered = 0

    @classmethod
    def from_url(cls, params, **_):
        path = params.device("replay://path/to.log")
        speed = params.get("speed", float, 0.0)
        if speed < 0:
            raise HalError(f"{params.url}: 'speed' must be >= 0")
        params.done()
        return cls(path, speed)

    def _next(self):
        if self._pending is not None:
            rec, self._pending = self._pending, None
            return rec
        if self.finished:
            return None
        try:
            return next(self._records)
        except StopIteration:
            self.finished = True
            self.warning = self._log.warning
        return None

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
                "replay_skipped": self._log.skipped}
