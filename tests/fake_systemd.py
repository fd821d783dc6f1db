"""A stand-in for systemd's service manager, for tests: the sd_notify socket, the
watchdog rule (no WATCHDOG=1 for WatchdogSec after READY: the service is killed)
and Restart=on-failure (a killed service is started again)."""

import os
import socket
import subprocess
import threading
import time


class FakeServiceManager:
    def __init__(self, folder, watchdog_sec=1.0):
        self.path = os.path.join(str(folder), "notify.sock")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.watchdog_sec = watchdog_sec
        self.messages = []  # (monotonic time, start number, {key: value})
        self.kills = []  # monotonic times the watchdog killed the service
        self.process = None
        self.starts = 0
        self._stop = threading.Event()
        self._thread = None

    def env(self):
        return dict(os.environ, NOTIFY_SOCKET=self.path, WATCHDOG_USEC=str(int(self.watchdog_sec * 1e6)))

    def start(self, cmd, cwd=None, restart=True):
        """Start `cmd` as the service and watch it until `stop()`."""
        self.cmd, self.cwd, self.restart = cmd, cwd, restart
        self._spawn()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _spawn(self):
        self.starts += 1
        self.process = subprocess.Popen(self.cmd, cwd=self.cwd, env=self.env(), stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True)
        self._last_ping = None

    def _watch(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536).decode()
                fields = dict(line.split("=", 1) for line in data.split("\n") if "=" in line)
                self.messages.append((time.monotonic(), self.starts, fields))
                if "READY" in fields or "WATCHDOG" in fields:
                    self._last_ping = time.monotonic()
            except socket.timeout:
                pass
            ready = any(s == self.starts and "READY" in f for _, s, f in self.messages)
            if ready and self._last_ping is not None and time.monotonic() - self._last_ping > self.watchdog_sec \
                    and self.process.poll() is None:
                self.kills.append(time.monotonic())  # systemd: "Watchdog timeout", SIGABRT
                self.process.kill()
                self.process.wait()
                if self.restart:
                    self._spawn()

    def of_start(self, n, key):
        """The times of start `n`'s messages that set `key`."""
        return [t for t, s, f in self.messages if s == n and key in f]

    def wait_for(self, n, key, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.of_start(n, key):
                return True
            time.sleep(0.05)
        return False

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.sock.close()
