"""The log format: a stream of msgpack maps, each with a `type` and a time `t`
(float s, one monotonic clock for all records). See docs/log-format.md.

`LogWriter` appends records; `LogReader`, the reader every command uses, yields
every complete valid record of a log, skipping (and counting) bad ones and
stopping quietly at a cut; `read_log`, strict, raises `LogError` naming the
record (index, type, t) and field at the first bad one. Records of unknown
types are passed through unvalidated for the caller to skip.
"""

import math
import os
import time

import msgpack

from onboard.errors import LogError
from onboard.logs.records import is_finite_number, is_landmark_id
from onboard.safe_files import open_regular

LOG_VERSION = 1
MAX_RECORD_BYTES = 16 * 1024 * 1024  # no single record may claim more (hostile length fields)
READ_SIZE = 64 * 1024  # bytes per read while unpacking: msgpack's default reads 1 MB and buffers up to 4 MB (the loop's memory)
# Ranges every numeric field is checked against (docs/log-format.md): beyond them a
# number is not a reading but damage, and one would overflow or poison what uses it.
TIME_LIMIT = 1e10  # s: |t| (a monotonic clock, or Unix time, both far below)
ANGLE_LIMIT = 4 * math.pi  # rad: |pan|, |tilt|, |theta|, |dtheta|, |angle_min|, joint angles
LENGTH_LIMIT = 1e4  # m: |dx|, |dy|, |x|, |y|, distances, ranges (inf stays allowed for a scan's no-return)
READING_LIMIT = 1e4  # |value| of any other reading in a `joints` map (accelerations m/s^2, loads)
MAX_IMAGE_SIDE = 4096  # px: a frame's width and height


class LogWriter:
    """Append records to a new log file. `flush()` makes everything so far durable on
    disk; `durable` counts the records known to be there. A write error (a full
    disk) cuts the file back to its last durable record, so the log always reads
    back whole, and raises the OSError. `exclusive`: never replace an existing file
    (O_EXCL: not even a FIFO or a link someone planted under that name)."""

    BUFFER = 64 * 1024  # bytes held before they are written out

    def __init__(self, path, exclusive=False):
        self.path = path
        flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC) | getattr(os, "O_CLOEXEC", 0)
        self._fd = os.open(path, flags, 0o644)
        self._packer = msgpack.Packer(use_bin_type=True)
        self._buf = bytearray()
        self._ends = []  # where each buffered record ends in _buf
        self.records = 0  # records written (buffered or on the file)
        self.durable = 0  # records synced to disk
        self._on_file = (0, 0)  # (records, bytes) wholly on the file
        self._durable_bytes = 0
        self.lost = 0  # records written but cut back after a write error
        self._os_write = os.write  # (the soak's disk-full fault replaces it)

    def write(self, record: dict):
        """Append one record (TypeError or ValueError for one msgpack cannot pack, nothing written)."""
        self._buf += self._packer.pack(record)
        self._ends.append(len(self._buf))
        self.records += 1
        if len(self._buf) >= self.BUFFER:
            self._drain()

    def _drain(self):
        """The buffer onto the file; on an error the file is cut back to its last durable record."""
        done = 0
        try:
            while done < len(self._buf):  # (a copy, not a view: a failed write's traceback may keep its argument)
                done += self._os_write(self._fd, bytes(self._buf[done:]) if done else self._buf)
        except OSError:
            self._cut_back()
            raise
        self._on_file = (self._on_file[0] + len(self._ends), self._on_file[1] + done)
        self._buf.clear()
        self._ends.clear()

    def _cut_back(self):
        self._buf.clear()
        self._ends.clear()
        self.lost += self.records - self.durable
        self.records = self.durable
        self._on_file = (self.durable, self._durable_bytes)
        try:
            os.ftruncate(self._fd, self._durable_bytes)  # needs no space: a full disk allows it
            os.lseek(self._fd, self._durable_bytes, os.SEEK_SET)
        except OSError:
            pass

    def flush(self):
        self._drain()
        try:
            os.fsync(self._fd)
        except OSError:
            self._cut_back()
            raise
        self.durable, self._durable_bytes = self._on_file

    def close(self):
        """Write out what is buffered (not synced: see flush) and close; safe to call twice."""
        if self._fd is None:
            return
        try:
            self._drain()
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Invalid(Exception):
    """What is wrong with a record, relative to it; validate_record adds where it is.
    (The location is formatted only for a bad record: the loop validates every one.)"""


def _num(rec, key, optional=False, limit=None):
    """rec[key] as a finite number, |value| <= limit when one is given."""
    v = rec.get(key)
    if type(v) is float and limit is not None and -limit <= v <= limit:  # the common case (NaN fails it)
        return v
    if v is None and optional:
        return None
    if key not in rec:
        raise _Invalid(f"missing field '{key}'")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Invalid(f"field '{key}' must be a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise _Invalid(f"field '{key}' is not finite ({v})")
    if limit is not None and not -limit <= v <= limit:
        raise _Invalid(f"field '{key}' is out of range ({v:g}; |{key}| <= {limit:g})")
    return v


def _check_observations(rec):
    obs = rec.get("observations")
    if not isinstance(obs, list):
        raise _Invalid("field 'observations' must be a list")
    for k, o in enumerate(obs):
        try:
            _check_observation(o)
        except _Invalid as e:
            raise _Invalid(f"observations[{k}]: {e}") from None


def _check_observation(o):
    if not isinstance(o, dict):
        raise _Invalid("must be a map")
    if not is_landmark_id(o.get("landmark")):
        raise _Invalid("field 'landmark' must be a landmark id (string or integer)")
    _num(o, "bearing")  # finite here; the sensor model rejects one outside (-pi, pi] by itself, keeping the rest
    d = _num(o, "distance", optional=True, limit=LENGTH_LIMIT)
    if d is not None and d < 0:
        raise _Invalid(f"field 'distance' is negative ({d})")
    if "confidence" in o:
        c = _num(o, "confidence")
        if not 0 <= c <= 1:
            raise _Invalid(f"field 'confidence' must be in [0, 1], got {c}")


_REQUIRED = {  # field -> its range
    "odometry": {"dx": LENGTH_LIMIT, "dy": LENGTH_LIMIT, "dtheta": ANGLE_LIMIT},
    "truth": {"x": LENGTH_LIMIT, "y": LENGTH_LIMIT, "theta": ANGLE_LIMIT},
    "estimate": {"x": LENGTH_LIMIT, "y": LENGTH_LIMIT, "theta": ANGLE_LIMIT, "confidence": 1.0},
}


def validate_record(rec, index):
    """Check one record; raise LogError naming it (index, type, time) and the field. Returns the record."""
    if not isinstance(rec, dict):
        raise LogError(f"record {index}: not a map (got {type(rec).__name__})")
    kind = rec.get("type")
    if not isinstance(kind, str):
        raise LogError(f"record {index}: missing or non-string 'type'")
    try:
        _check(rec, kind, index)
    except _Invalid as e:
        shown = kind if kind.isprintable() else repr(kind)  # errors stay one line, whatever the type says
        t = rec.get("t")
        at = f", t={t:.3f}" if isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) else ""
        raise LogError(f"record {index} ({shown}{at}): {e}") from None
    return rec


def _check(rec, kind, index):
    _num(rec, "t", limit=TIME_LIMIT)
    if index == 0 and kind != "header":
        raise _Invalid("the first record must be the header")
    if kind == "header":
        if index != 0:
            raise _Invalid("a header may only come first")
        if rec.get("version") != LOG_VERSION:
            raise _Invalid(f"unsupported log version {rec.get('version')!r} (this reader reads {LOG_VERSION})")
        if not isinstance(rec.get("field"), (str, dict)) and not isinstance(rec.get("map"), str):
            raise _Invalid("field 'field' must be a field name or an inline field table "
                           "(or 'map' a map YAML path, for a laser robot)")
    elif kind == "landmarks":
        _check_observations(rec)
    elif kind == "frame":
        for key in ("width", "height"):
            v = _num(rec, key, limit=MAX_IMAGE_SIDE)
            if not (isinstance(v, int) and v > 0):
                raise _Invalid(f"field '{key}' must be a positive integer (at most {MAX_IMAGE_SIDE})")
        for key in ("pan", "tilt"):  # optional: a camera-only backend's frames take them from the joints
            _num(rec, key, optional=True, limit=ANGLE_LIMIT)
        if not isinstance(rec.get("data"), (bytes, bytearray)):
            raise _Invalid("field 'data' must be raw bytes (msgpack bin)")
        if len(rec["data"]) != rec["width"] * rec["height"] * 3:
            raise _Invalid(f"field 'data' has {len(rec['data'])} bytes, "
                           f"{rec['width']}x{rec['height']} YCbCr needs {rec['width'] * rec['height'] * 3}")
    elif kind == "scan":
        for key in ("angle_min", "angle_increment"):
            _num(rec, key, limit=ANGLE_LIMIT)
        ranges, reflector = rec.get("ranges"), rec.get("reflector")
        if not isinstance(ranges, list) or not isinstance(reflector, list):
            raise _Invalid("fields 'ranges' and 'reflector' must be lists")
        if len(ranges) != len(reflector):
            raise _Invalid(f"{len(ranges)} ranges but {len(reflector)} reflector flags")
        for i, r in enumerate(ranges):
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not (0 <= r <= LENGTH_LIMIT or r == math.inf):
                raise _Invalid(f"ranges[{i}] must be a number in [0, {LENGTH_LIMIT:g}] m or inf (no return), got {r!r}")
    elif kind == "stats":
        if not isinstance(rec.get("stats"), dict):
            raise _Invalid("field 'stats' must be a map")
    elif kind == "particles":  # its contents are checked by the localizer that takes it (Localizer.restore)
        if not isinstance(rec.get("state"), dict):
            raise _Invalid("field 'state' must be a map")
    elif kind == "joints":
        joints = rec.get("joints")
        if not isinstance(joints, dict):
            raise _Invalid("field 'joints' must be a map of joint name to angle")
        for name in joints:
            if not isinstance(name, str):
                raise _Invalid(f"joints: a joint name must be a string, got {type(name).__name__}")
            try:
                _num(joints, name, limit=READING_LIMIT if name.startswith(("acc_", "load_")) else ANGLE_LIMIT)
            except _Invalid as e:
                raise _Invalid(f"joints: {e}") from None
    for key, limit in _REQUIRED.get(kind, {}).items():
        _num(rec, key, limit=limit)


def utc_text(unix) -> str:
    """A time in s since 1970 as ISO 8601 UTC, to the millisecond."""
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(unix)) + f".{int(unix % 1 * 1e3):03d}Z"


def wall_clock_now() -> dict:
    """A header's `wall_clock` for a run starting now: `unix` (s since 1970) and `utc`."""
    now = time.time()
    return {"unix": round(now, 6), "utc": utc_text(now)}


def wall_clock_start(header):
    """The wall clock at loop time 0 a header records (s since 1970), or None."""
    wall = header.get("wall_clock")
    unix = wall.get("unix") if isinstance(wall, dict) else None
    return float(unix) if is_finite_number(unix) and 0 < unix < 1e11 else None


def _entries(path):
    """(record, None) for each valid record of a log, (None, LogError naming the record) for each bad one;
    a LogError raised for damage that ends the reading (undecodable bytes, a cut)."""
    try:
        f = open_regular(path)
    except (OSError, ValueError) as e:
        raise LogError(f"{path}: cannot open: {getattr(e, 'strerror', None) or e}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=MAX_RECORD_BYTES, read_size=READ_SIZE,
                                   strict_map_key=False)
        index, end = 0, 0
        while True:
            try:
                rec = next(unpacker)
            except StopIteration:
                break
            except (ValueError, msgpack.UnpackException, TypeError) as e:
                raise LogError(f"{path}: record {index} at byte {end}: not valid msgpack ({type(e).__name__})") from None
            end = unpacker.tell()
            try:
                yield validate_record(rec, index), None
            except LogError as e:
                if index == 0:  # no valid header: not a log this reader reads
                    what = "" if isinstance(rec, dict) else " (not a legged-mcl log: its first record is no header)"
                    raise LogError(f"{path}: {e}{what}") from None
                yield None, e
            index += 1
        if index == 0:
            raise LogError(f"{path}: empty log (no header)")
        if end < size:
            raise LogError(f"{path}: truncated: record {index} at byte {end} is incomplete ({size - end} bytes)")


def read_log(path):
    """Yield the validated records of the log at `path`; LogError at the first bad
    record, after every record before it was yielded (strict: tests, and logs we wrote)."""
    for rec, error in _entries(path):
        if error is not None:
            raise LogError(f"{path}: {error}")
        yield rec


class LogReader:
    """The one way every command reads a log (docs/log-format.md, "Damaged logs"):
    iterating yields every complete, valid record. A record that fails validation
    is skipped and counted (`skipped`); undecodable bytes or a cut end the reading
    quietly (`ended`, why). A log without a valid header raises LogError at once.
    `damage` is the one-line warning for the user, None for an intact log."""

    def __init__(self, path):
        self.path = path
        self.skipped, self.first_skipped, self.ended = 0, None, None
        self._entries = _entries(path)
        self.header = next(self._entries)[0]  # a bad or missing header raises: not a log this reads

    def _next(self):
        while True:
            try:
                rec, error = next(self._entries)
            except StopIteration:
                return None
            except LogError as e:
                self.ended = str(e)
                return None
            if error is None:
                return rec
            self.skipped += 1
            self.first_skipped = self.first_skipped or str(error)

    def __iter__(self):
        """The records after the header."""
        return iter(self._next, None)

    @property
    def warning(self):
        """`LOG: damage`, the one line every command prints for a damaged log; None for an intact one."""
        return self.damage and f"{self.path}: {self.damage}"

    @property
    def damage(self):
        parts = []
        if self.skipped:
            parts.append(f"{self.skipped} bad record(s) skipped (the first: {self.first_skipped})")
        if self.ended:
            parts.append(f"reading ended early, every complete record before it used: {self.ended}")
        return "; ".join(parts) or None
