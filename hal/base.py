"""The HAL's one small interface: a backend delivers what the robot sensed as
log-format records (docs/log-format.md) and takes the loop's commands.

- `poll()`: the records that arrived since the last call, in time order, never
  blocking: `odometry` (robot-frame increments), `joints` (head pan/tilt and
  leg angles by name, rad), `landmarks` (one per camera frame) or `frame`
  (camera images), `scan` (range scanners: beam angles, ranges, reflector
  flags), and `truth` from simulators. An empty list means nothing new.
- `walk(vx, vy, vtheta)` (m/s, m/s, rad/s, robot frame) and `head(pan, tilt)`
  (rad): commands, latest wins.
- `status()`: a flat map of counters (frames, errors, reconnects...) for telemetry.
- `header`: the log header describing the source (field, seed, rate...).
- `replays_a_log`: True when `header` is a recording's (replay://): the run then
  takes the recorded settings (onboard.runtime.settings) so that it is the recorded run.
- `simulated`: True for a simulator: its `poll()` is the simulation's work (stepping
  the world, rendering frames), which the loop times as its `sim` stage, apart
  from the robot's own cycle.
- `validated`: True when every record `poll()` returns has already passed the log
  format's checks (onboard.logs.log_format.validate_record, as a log's reader checks
  each record): the driver does not check them a second time.
- `finished`: True once a finite source (a log) has nothing more to give;
  `warning`: a one-line message the loop should print once (e.g. a truncated log).

A backend that only has a camera or only joints implements the same interface
and returns the records it has. Backends are chosen by URL (`hal.registry`).
"""

from urllib.parse import parse_qs, urlsplit

from onboard.errors import HalError


class Backend:
    header: dict = {}
    replays_a_log: bool = False
    validated: bool = False
    simulated: bool = False
    finished: bool = False
    warning: str | None = None

    def poll(self) -> list:
        raise NotImplementedError

    def walk(self, vx, vy, vtheta):
        """Walk command; backends without legs ignore it."""

    def head(self, pan, tilt=0.0):
        """Head command; backends without a head ignore it."""

    def status(self) -> dict:
        return {}

    def close(self):
        """Release the device; safe to call twice."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class UrlParams:
    """A backend URL's query parameters, read once each with one-line errors."""

    def __init__(self, url):
        self.url = url
        parts = urlsplit(url)
        self.scheme, self.netloc, self.path = parts.scheme, parts.netloc, parts.path
        try:
            query = parse_qs(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
        except ValueError:
            raise HalError(f"{url}: malformed query '{parts.query}'") from None
        self._query = {k: v[-1] for k, v in query.items()}
        self._used = set()

    @property
    def query(self):
        """The parameter names given (a backend may dispatch on them)."""
        return frozenset(self._query)

    def device(self, example):
        """The URL's path part (netloc + path: `scheme:///dev/x` and `scheme://x` both
        work); a one-line error showing `example` when it is empty."""
        path = self.netloc + self.path
        if not path:
            raise HalError(f"{self.url}: no device or path ({example})")
        return path

    def get(self, name, kind=str, default=None):
        self._used.add(name)
        if name not in self._query:
            return default
        raw = self._query[name]
        try:
            return kind(raw)
        except ValueError:
            raise HalError(f"{self.url}: parameter '{name}' must be {kind.__name__}, got '{raw}'") from None

    def done(self):
        """Reject parameters no one asked for (a typo should not pass silently)."""
        unknown = sorted(set(self._query) - self._used)
        if unknown:
            raise HalError(f"{self.url}: unknown parameter(s) {', '.join(unknown)} (known: {', '.join(sorted(self._used))})")
