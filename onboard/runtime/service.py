"""The runtime as a systemd service: sd_notify over `$NOTIFY_SOCKET`, with the
standard library's socket module (no libsystemd, no new dependency).

The protocol (sd_notify(3)): newline-separated `KEY=VALUE` assignments in one
datagram to the AF_UNIX socket `$NOTIFY_SOCKET` names (a path, or an abstract
name when it starts with '@'). The loop sends
  READY=1       once the HAL is open and the first estimate exists (Type=notify:
                systemd counts the service started only then)
  WATCHDOG=1    every half of `$WATCHDOG_USEC` (systemd sets it from the unit's
                WatchdogSec), from the loop itself: a loop that hangs stops pinging
                and systemd kills and restarts it (Restart=on-failure)
  STATUS=...    a one-line summary for `systemctl status`, with the pings
  STOPPING=1    when SIGTERM (or Ctrl-C) ends the loop, before the recording is closed.
Outside systemd (no `$NOTIFY_SOCKET`) every call does nothing. Nothing here
raises or blocks: the socket is non-blocking and a failed send is counted.
"""

import os
import socket

MAX_STATUS = 200  # characters of a STATUS line


class ServiceNotifier:
    def __init__(self, environ=None):
        env = os.environ if environ is None else environ
        self.address = _address(env.get("NOTIFY_SOCKET", ""))
        self.watchdog_interval = _watchdog_interval(env)  # s between pings (None: no watchdog asked for)
        self.sent = self.failed = 0
        self.ready = self.stopping = False
        self._next_ping = None
        self._sock = None
        if self.address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError:
                self.failed += 1
                self._sock = None

    @property
    def active(self) -> bool:
        return self._sock is not None

    def notify(self, *assignments) -> bool:
        """Send `KEY=VALUE` assignments in one datagram; False (and counted) if it failed."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(assignments).encode("utf-8", "replace"), self.address)
        except OSError:  # the manager gone, its queue full: never the loop's problem
            self.failed += 1
            return False
        self.sent += 1
        return True

    def send_ready(self, status=""):
        if not self.ready:
            self.ready = True
            self.notify("READY=1", *_status(status))

    def tick(self, now, status=""):
        """Called once a cycle with the monotonic time (s): a WATCHDOG ping when one is
        due, with `status` (a string, or a function making one only then)."""
        if self.watchdog_interval is None or self._sock is None:
            return
        if self._next_ping is None or now >= self._next_ping:
            self._next_ping = now + self.watchdog_interval
            self.notify("WATCHDOG=1", *_status(status() if callable(status) else status))

    def send_stopping(self, status="stopping"):
        if not self.stopping:
            self.stopping = True
            self.notify("STOPPING=1", *_status(status))

    def counters(self) -> dict:
        return {"service_notify_sent": self.sent, "service_notify_failed": self.failed}

    def close(self):
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _address(value):
    """The socket address `$NOTIFY_SOCKET` names, or None (unset, or not a unix socket)."""
    if not value:
        return None
    if value.startswith("@"):
        return "\0" + value[1:]  # the abstract namespace
    if value.startswith("/"):
        return value
    return None  # e.g. vsock:... (virtual machines): not for a robot's loop


def _watchdog_interval(env):
    """Half of `$WATCHDOG_USEC` in s, when it is set for this process (`$WATCHDOG_PID` unset or ours)."""
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    pid = env.get("WATCHDOG_PID")
    if usec <= 0 or (pid and pid != str(os.getpid())):
        return None
    return usec / 2e6


def _status(text):
    text = " ".join(str(text).split())[:MAX_STATUS]
    return (f"STATUS={text}",) if text else ()
