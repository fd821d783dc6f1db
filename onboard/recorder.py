"""Recording without stalling the loop: records go into a bounded queue and a
writer thread appends them to the log (onboard.logformat). When the queue is
full the record is dropped and counted, never waited for; `close()` drains
the queue, writes a final `recording` record with the drop count, and syncs
the file to disk.
"""

import queue
import threading

from onboard.logformat import LogWriter

_STOP = object()


class Recorder:
    def __init__(self, path, header, max_queue=4096, flush_every=2.0):
        self.writer = LogWriter(path)
        self.path = path
        self.dropped = 0
        self.error = None  # first write error (disk full...): recording stops, the loop does not
        self._q = queue.Queue(maxsize=max_queue)
        self._flush_every = flush_every
        self.writer.write(header)
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    @property
    def written(self):
        return self.writer.records

    def put(self, record):
        """Queue one record; never blocks. Returns False when it had to be dropped."""
        if self.error is not None:
            self.dropped += 1
            return False
        try:
            self._q.put_nowait(record)
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def _run(self):
        last_t = None
        while True:
            rec = self._q.get()
            if rec is _STOP:
                return
            if self.error is not None:
                continue
            try:
                self.writer.write(rec)
                t = rec.get("t")
                if last_t is None or (isinstance(t, (int, float)) and t - last_t >= self._flush_every):
                    self.writer.flush()  # bounded loss on a power cut
                    last_t = t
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
                self.writer.write({"type": "recording", "t": t if t is not None else 0.0, "dropped": self.dropped})
                self.writer.flush()
            except OSError as e:
                self.error = f"{self.path}: recording stopped: {e}"
        self.writer.close()
