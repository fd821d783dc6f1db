"""The recordings directory's disk budget, kept by its own thread.

A robot that records every run ([runtime] record_runs) fills its disk; the
budget ([runtime] recordings_budget_mb) bounds what the directory holds. Every
`interval` s the keeper adds up the `.log` files in it, and while they pass the
budget removes the oldest finished ones (by modification time), never one
being written (`current()` names those: the run's recording, a control-channel
one, one still closing). Only regular `.log` files directly in the directory
are counted or removed: never a link, a sub-folder or another file a user put
there. It runs in its own thread so that a slow or hung disk stalls it, not
the loop; the loop reads its figures (`counters()`, on the `stats` topic) and
its one-line events (`take_events()`, for the console and the `error` topic).
"""

import os
import stat
import threading
from collections import deque

MB = 1024 * 1024


class RecordingsBudget:
    def __init__(self, directory, budget_mb, current=lambda: (), interval=5.0, start=True):
        self.directory = str(directory)
        self.budget_bytes = int(budget_mb * MB)  # 0: no limit (still measured)
        self.current = current
        self.interval = interval
        self.bytes = self.files = self.removed = self.removed_bytes = self.errors = 0
        self.free_bytes = -1  # of the disk holding the directory (-1: unknown)
        self.over_budget = False  # the recordings being written pass the budget on their own
        self._events = deque(maxlen=16)
        self._stop = threading.Event()
        self._thread = None
        if start:
            self._thread = threading.Thread(target=self._run, name="recordings-budget", daemon=True)
            self._thread.start()

    def _run(self):
        while True:
            try:
                self.enforce()
            except Exception as e:  # never the loop's problem; counted and said once per kind
                self.errors += 1
                self._events.append(f"recordings budget: {type(e).__name__}: {e}")
            if self._stop.wait(self.interval):
                return

    def enforce(self):
        """One pass: measure, and remove the oldest finished recordings while over budget."""
        logs = list(_logs(self.directory))
        busy = _identities(self.current())
        total = sum(size for _, size, _, _ in logs)
        if self.budget_bytes and total > self.budget_bytes:
            finished = sorted((e for e in logs if e[3] not in busy), key=lambda e: e[2])
            gone, gone_bytes = [], 0
            for path, size, _, _ in finished:
                if total <= self.budget_bytes:
                    break
                try:
                    os.unlink(path)
                except FileNotFoundError:
                    pass  # someone else removed it: it no longer counts either way
                except OSError as e:
                    self.errors += 1
                    self._events.append(f"recordings budget: cannot remove {path}: {e.strerror}")
                    continue
                total -= size
                gone.append(os.path.basename(path))
                gone_bytes += size
            if gone:
                self.removed += len(gone)
                self.removed_bytes += gone_bytes
                self._events.append(f"recordings over the {self.budget_bytes / MB:.0f} MB budget: removed the "
                                    f"{len(gone)} oldest ({gone_bytes / MB:.1f} MB: {', '.join(gone[:3])}"
                                    f"{', ...' if len(gone) > 3 else ''})")
            logs = list(_logs(self.directory))
            total = sum(size for _, size, _, _ in logs)
        self.bytes, self.files = total, len(logs)
        over = bool(self.budget_bytes) and total > self.budget_bytes
        if over and not self.over_budget:
            self._events.append(f"recordings: the recording being written passes the {self.budget_bytes / MB:.0f} MB "
                                "budget on its own (it is never removed; a full disk suspends it)")
        self.over_budget = over
        try:
            st = os.statvfs(self.directory)
            self.free_bytes = st.f_bavail * st.f_frsize
        except OSError:
            self.free_bytes = -1

    def take_events(self):
        """The one-line events since the last call (removals, errors)."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def counters(self) -> dict:
        return {"recordings_mb": round(self.bytes / MB, 2), "recordings_files": self.files,
                "recordings_budget_mb": round(self.budget_bytes / MB, 2), "recordings_removed": self.removed,
                "recordings_removed_mb": round(self.removed_bytes / MB, 2),
                "recordings_free_mb": round(self.free_bytes / MB, 2) if self.free_bytes >= 0 else -1,
                "recordings_over_budget": int(self.over_budget), "recordings_budget_errors": self.errors}

    def close(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def _logs(directory):
    """(path, bytes, mtime, identity) of the regular `.log` files directly in `directory`."""
    try:
        entries = list(os.scandir(directory))
    except FileNotFoundError:
        return
    for entry in entries:
        if not entry.name.endswith(".log") or entry.name.startswith("."):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if stat.S_ISREG(st.st_mode):
            yield entry.path, st.st_size, st.st_mtime, (st.st_dev, st.st_ino)


def _identities(paths):
    """(device, inode) of the files that exist among `paths`."""
    out = set()
    for p in paths:
        try:
            st = os.stat(p)
        except (OSError, TypeError, ValueError):
            continue
        out.add((st.st_dev, st.st_ino))
    return out
