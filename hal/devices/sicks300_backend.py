"""`sicks300:///dev/ttyUSB0?baud=500000`: a SICK S300 laser scanner's continuous
data output over RS-422 (telegrams: hal/devices/sicks300.py), as a range-scanner backend.

Each complete, CRC-checked telegram becomes a `scan` record (log format):
`t` (s, host monotonic clock at reception), `angle_min` (rad), `angle_increment`
(rad), `ranges` (m, 0 where nothing was measured) and `reflector` (0/1 per beam).
The port handling (non-blocking reads, reconnection with backoff, outage
counters) is the serial backend's. Untested on a real S300 here.
"""

import time

from hal.devices import sicks300
from hal.devices.serial_backend import SerialBackend


class S300Reader(sicks300.S300Reader):
    def resync(self):  # what the serial backend calls after reconnecting
        self.buf.clear()


class SickS300Backend(SerialBackend):
    def __init__(self, port, baud=500000, timeout=1.0, clock=time.monotonic):
        super().__init__(port, baud, timeout, clock)
        self.reader = S300Reader()
        self.header["scanner"] = "sick-s300"

    @classmethod
    def from_url(cls, params, **_):
        return cls(*cls.port_parameters(params, 500000))

    def _decode(self, chunk):
        out = []
        for scan in self.reader.feed(chunk):
            self._last_frame = self.clock()
            out.append({"type": "scan", "t": self.clock(), "angle_min": float(sicks300.ANGLES[0]),
                        "angle_increment": float(sicks300.ANGLES[1] - sicks300.ANGLES[0]),
                        "ranges": scan.ranges.tolist(), "reflector": scan.reflector.astype(int).tolist(),
                        "scan_number": scan.scan_number})
        return out

    def walk(self, vx, vy, vtheta):
        """A scanner takes no commands."""

    def head(self, pan, tilt=0.0):
        """A scanner takes no commands."""

    def status(self):
        base = super().status()
        keep = {k: v for k, v in base.items() if k in ("serial_link_alive", "serial_outages", "serial_reconnects",
                                                        "serial_outage_seconds")}
        return {**keep, **{f"s300_{k}": v for k, v in self.reader.counters.as_dict().items()}}
