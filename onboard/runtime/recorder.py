"""Recording without stalling the loop: records go into a bounded queue and a
writer thread appends them to the log (onboard.logs.log_format). When the queue is
full the record is dropped and counted, never waited for. The writer syncs
the file to disk at least every `flush_every` s of wall time, so a crash or a
power cut loses at most that much; the log then reads back to its last
complete record, with a warning. A record that would not read back (bad
sensor data: a NaN bearing, a string for a time) is written as an `invalid`
record saying why, so the log stays readable past it. `close()` drains the
queue and writes a final `recording` record with the counters.

A write error (a full disk, a pulled USB stick) suspends the recording, not
the loop: the log is cut back to its last record synced to disk (so it reads
back whole), `error` says why in one line, `errors` counts the episodes, and
every record not on disk meanwhile is counted in `dropped`, so the records on
disk plus `dropped` are what the loop handed in. Every RETRY_SECONDS the
writer tries again; once the disk takes writes, recording resumes with a `gap`
record saying how many records are missing and why. No method raises for a
disk's sake: `close()` on a full disk returns quietly.

`open_in_thread`: the file is created by the writer thread, not the caller's
(the control channel's record_start: a hung filesystem must not hang the
loop); an error opening it arrives in `error` like a write error.
"""

import os
import queue
import threading
import time

from onboard.errors import LogError
from onboard.logs.log_format import LogWriter, validate_record

_STOP = object()
RETRY_SECONDS = 2.0  # between attempts to resume a suspended recording


MAX_QUEUED_BYTES = 4 * 1024 * 1024  # of image data waiting for the writer: 40 camera frames (a slow card must not fill RAM)


def _image_bytes(record):
    """The bulk a record carries (a camera frame's pixels), for the queue's byte bound."""
    data = record.get("data") if isinstance(record, dict) else None
    return len(data) if isinstance(data, (bytes, bytearray, memoryview)) else 0


class Recorder:
    def __init__(self, path, header, max_queue=4096, flush_every=2.0, exclusive=False, open_in_thread=False,
                 max_queued_bytes=MAX_QUEUED_BYTES):
        self.path = path
        self._dropped_put = 0  # by put(), in the caller's thread
        self._dropped_writer = 0  # by the writer thread (each counter has one writer: no lost increments)
        self.invalid = 0  # records written as `invalid` (they would not read back)
        self.error = None  # the latest open or write error (disk full...), one line
        self.errors = 0  # episodes: each suspends the recording until the disk takes writes again
        self.suspended = False
        self.writer = None
        self._lost_counted = 0  # of writer.lost
        self._header, self._exclusive = header, exclusive
        self._q = queue.Queue(maxsize=max_queue)
        self.max_queued_bytes = max_queued_bytes
        self._bytes_put = 0  # image bytes queued, by put() (each counter has one writer)
        self._bytes_taken = 0  # image bytes taken off the queue, by the writer thread
        self._flush_every = flush_every
        self._trailer_t = None
        if not open_in_thread:
            self._open()  # OSError to the caller
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _open(self):
        parent = os.path.dirname(self.path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        self.writer = LogWriter(self.path, exclusive=self._exclusive)
        self.writer.write(self._header)
        self.writer.flush()  # the header is on disk before anything else

    @property
    def dropped(self):
        """Records handed in that are not in the log (queue full, or a write error)."""
        return self._dropped_put + self._dropped_writer

    @property
    def written(self):
        """Records written to the log so far, the header included."""
        return self.writer.records if self.writer is not None else 0

    @property
    def on_disk(self):
        """Records known to be synced to disk, the header included."""
        return self.writer.durable if self.writer is not None else 0

    def put(self, record, validated=False):
        """Queue one record; never blocks. Returns False when it had to be dropped.
        `validated`: the caller already checked it (validate_record), not checked again."""
        if self.suspended:
            self._dropped_put += 1
            return False
        size = _image_bytes(record)
        if size and self._bytes_put - self._bytes_taken + size > self.max_queued_bytes:
            self._dropped_put += 1  # the writer is that far behind: frames would fill the robot's memory
            return False
        try:
            self._q.put_nowait((record, validated))
        except queue.Full:
            self._dropped_put += 1
            return False
        self._bytes_put += size
        return True

    def _run(self):
        if self.writer is None:
            try:
                self._open()
            except OSError as e:
                self._failed(e)
        last_flush, last_t, pending = time.monotonic(), 0.0, False
        missing_from = 0  # `dropped` when the recording was suspended
        while True:
            try:
                item = self._q.get(timeout=min(self._flush_every, RETRY_SECONDS) if self.suspended else self._flush_every)
            except queue.Empty:
                item = None
            if item is not None and item is not _STOP:
                self._bytes_taken += _image_bytes(item[0])  # off the queue, written or not
            if item is _STOP:
                self._finish(last_t)
                return
            if self.suspended:
                if item is not None:
                    self._dropped_writer += 1  # queued before the error: not on disk either
                if self.writer is not None and time.monotonic() - last_flush >= RETRY_SECONDS:
                    last_flush = time.monotonic()
                    self._resume(last_t, missing_from)
                continue
            missing_from = self.dropped
            try:
                if item is not None:
                    rec, validated = item
                    try:
                        if not validated:
                            validate_record(rec, 1)
                        last_t = rec["t"]
                    except LogError as e:  # bad data is evidence: kept, as a record readers skip
                        rec = {"type": "invalid", "t": last_t, "reason": str(e)}
                        self.invalid += 1
                    try:
                        self.writer.write(rec)
                    except (TypeError, ValueError) as e:  # not packable (a set, a huge int): evidence too
                        self.writer.write({"type": "invalid", "t": last_t, "reason": f"not packable: {e}"})
                        self.invalid += 1
                    pending = True
                if pending and time.monotonic() - last_flush >= self._flush_every:
                    self.writer.flush()  # bounded loss on a crash or a power cut
                    last_flush, pending = time.monotonic(), False
            except OSError as e:
                self._failed(e)

    def _failed(self, exc):
        """The recording is suspended: what was written but is not on disk is counted as dropped."""
        reason = getattr(exc, "strerror", None) or str(exc)
        self.error = f"{self.path}: recording suspended: {reason}"
        self.errors += 1
        self.suspended = True
        self._count_lost()

    def _count_lost(self):
        if self.writer is not None:  # the log was cut back to its last synced record
            self._dropped_writer += self.writer.lost - self._lost_counted
            self._lost_counted = self.writer.lost

    def _resume(self, t, missing_from):
        """Try the disk again: a `gap` record, synced; on success the recording goes on."""
        try:
            self.writer.write({"type": "gap", "t": t, "dropped": self.dropped - missing_from, "reason": self.error})
            self.writer.flush()
        except OSError:
            self._lost_counted += 1  # the gap record itself, cut back: not one the loop handed in
            self._count_lost()
            return
        self.suspended = False

    def _finish(self, last_t):
        """In the writer thread: the trailer, a last sync, the file closed."""
        if self.writer is not None:
            try:  # a suspended recording too: the disk may take this much by now
                self.writer.write({"type": "recording", "t": self._trailer_t or last_t, "dropped": self.dropped,
                                   "written": self.writer.records - 1, "invalid": self.invalid})
                self.writer.flush()
            except OSError as e:
                self._lost_counted += 1  # the trailer itself, cut back
                if not self.suspended:
                    self._failed(e)
                self._count_lost()
            try:
                self.writer.close()
            except OSError as e:  # nothing left to save: the log already reads back to its last synced record
                self._failed(e)

    def close(self, t=None, wait=True):
        """Drain, write the trailer, sync, close; safe to call twice, never raises.
        `wait=False` leaves that to the writer thread (the loop's thread must not
        wait for a disk); `join()` waits for it later."""
        if self._trailer_t is None:
            self._trailer_t = t if t is not None else 0.0
            while True:
                try:
                    self._q.put(_STOP, timeout=0.1)
                    break
                except queue.Full:  # only while a stuck disk keeps the writer from draining
                    if not self._thread.is_alive():
                        break
        if wait:
            self.join()

    def join(self, timeout=None):
        self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        """Whether the writer thread still runs (the file is still being written)."""
        return self._thread.is_alive()
