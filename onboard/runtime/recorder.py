"""Recording without stalling the loop: records go into a bounded queue and a
writer thread appends them to the log (onboard.logs.log_format). When the queue is
full the record is dropped and counted, never waited for. The writer syncs
the file to disk at least every `flush_every` s of wall time, so a crash or a
power cut loses at most that much; the log then reads back to its last
complete record, with a warning. A record that would not read back (bad
sensor data: a NaN bearing, a string for a time) is written as an `invalid`
record saying why, so the log stays readable past it. `close()` drains the
queue and writes a final `recording` record with the counters.
"""

import queue
import threading
import time

from onboard.errors import LogError
from onboard.logs.log_format import LogWriter, validate_record

_STOP = object()


class Recorder:
    def __init__(self, path, header, max_queue=4096, flush_every=2.0):
        self.writer = LogWriter(path)
        self.path = path
        self.dropped = 0
        self.invalid = 0  # records written as `invalid` (they would not read back)
        self.error = None  # first write error (disk full...): recording stops, the loop does not
        self._q = queue.Queue(maxsize=max_queue)
        self._flush_every = flush_every
        self.writer.write(header)
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    @property
    def written(self):
        return self.writer.records

    def put(self, record, validated=False):
        """Queue one record; never blocks. Returns False when it had to be dropped.
        `validated`: the caller already checked it (validate_record), not checked again."""
        if self.error is not None:
            self.dropped += 1
            return False
        try:
            self._q.put_nowait((record, validated))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def _run(self):
        last_flush, last_t, pending = time.monotonic(), 0.0, False
        while True:
            try:
                rec = self._q.get(timeout=self._flush_every)
            except queue.Empty:
                rec = None
            if rec is _STOP:
                return
            try:
                if rec is not None and self.error is None:
                    rec, validated = rec
                    try:
                        if not validated:
                            validate_record(rec, 1)
                        last_t = rec["t"]
                    except LogError as e:  # bad data is evidence: kept, as a record readers skip
                        rec = {"type": "invalid", "t": last_t, "reason": str(e)}
                        self.invalid += 1
                    self.writer.write(rec)
                    pending = True
                if pending and self.error is None and time.monotonic() - last_flush >= self._flush_every:
                    self.writer.flush()  # bounded loss on a crash or a power cut
                    last_flush, pending = time.monotonic(), False
            except (OSError, TypeError, ValueError) as e:
                self.error = f"{self.path}: recording stopped: {e}"

    def close(self, t=None):
        """Drain, write the drop count, flush to disk. Safe to call twice."""
        if not self._thread.is_alive():
            return
        self._q.put(_STOP)
        self._thread.join()
        if self.error is None:
            try:
                self.writer.write({"type": "recording", "t": t if t is not None else 0.0, "dropped": self.dropped,
                                   "written": self.writer.records - 1, "invalid": self.invalid})
                self.writer.flush()
            except OSError as e:
                self.error = f"{self.path}: recording stopped: {e}"
        self.writer.close()
