"""Absolute-deadline pacing for the on-board loop.

Deadlines are start + k * period on the monotonic clock, so timing errors do
not accumulate (no drift). Overrun policy: when a cycle ends after the next
deadline, the deadlines it missed are counted as overruns and skipped; the
loop starts again at the first deadline still ahead. It never runs cycles
back to back to catch up (a burst would starve the controller and feed the
filter stale inputs). The clock and sleep are injectable for tests.

On a virtual clock (`--fast`) nothing real waits for a deadline, so nothing is
skipped: a late cycle is counted (`late_cycles`, and `overruns` the deadlines
it would have missed at the real rate) and the schedule is re-anchored at its
end, going on one period per cycle. The loop's time (the cycle's deadline) then depends on the cycle count
alone, and a `--fast` run is the same run on every machine, however loaded.
"""

import math
import time


class FixedRate:
    def __init__(self, rate_hz, clock=time.monotonic, sleep=time.sleep):
        if not rate_hz > 0:
            raise ValueError("rate must be > 0")
        self.period = 1.0 / rate_hz
        self.clock, self.sleep = clock, sleep
        self.skips = not getattr(clock, "virtual", False)  # a virtual clock's schedule never skips
        self.start = clock()
        self.k = 0  # index of the deadline the current cycle started at
        self.overruns = 0  # deadlines skipped
        self.late_cycles = 0  # cycles that ended after the next deadline

    def deadline(self, k=None):
        return self.start + (self.k if k is None else k) * self.period

    def slack(self):
        """Seconds left before the next deadline (negative when late)."""
        return self.deadline(self.k + 1) - self.clock()

    def wait(self):
        """Sleep until the next deadline (skipping missed ones); returns its index."""
        now = self.clock()
        next_k = self.k + 1
        if now > self.deadline(next_k):
            missed = math.floor((now - self.start) / self.period) - self.k
            self.late_cycles += 1
            self.overruns += missed
            if self.skips:
                next_k = self.k + missed + 1
            else:  # re-anchored: the schedule goes on from now, nothing skipped
                self.start += now - self.deadline(next_k)
        self.k = next_k
        delay = self.deadline() - now
        if delay > 0:
            self.sleep(delay)
        return self.k


class VirtualClock:
    """Real time spent working plus virtual time slept. A loop paced by it runs
    as fast as the machine allows, while its overruns are counted as they would
    be at the real rate (`--fast` replays, `bench --loop`); FixedRate skips no
    deadline on it (see the module's docstring)."""

    virtual = True

    def __init__(self):
        self._start = time.perf_counter()
        self._slept = 0.0

    def __call__(self):
        return time.perf_counter() - self._start + self._slept

    def sleep(self, seconds):
        self._slept += max(seconds, 0.0)
