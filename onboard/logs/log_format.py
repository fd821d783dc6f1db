"""The log format: a stream of msgpack maps, each with a `type` and a time `t`
(float s, one monotonic clock for all records). See docs/log-format.md.

`LogWriter` appends records; `read_log` yields validated records and raises
`LogError` naming the record (index, type, t) and field at the first bad one;
records of unknown types are passed through unvalidated for the caller to skip.
"""

import math
import os

import msgpack

from onboard.errors import LogError
from onboard.logs.records import is_landmark_id

LOG_VERSION = 1
MAX_RECORD_BYTES = 16 * 1024 * 1024  # no single record may claim more (hostile length fields)


class LogWriter:
    """Append records to a log file; `flush()` makes everything so far durable on disk."""

    def __init__(self, path):
        self.path = path
        self._f = open(path, "wb")
        self._packer = msgpack.Packer(use_bin_type=True)
        self.records = 0

    def write(self, record: dict):
        self._f.write(self._packer.pack(record))
        self.records += 1

    def flush(self):
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self):
        if not self._f.closed:
            self._f.flush()
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Invalid(Exception):
    """What is wrong with a record, relative to it; validate_record adds where it is.
    (The location is formatted only for a bad record: the loop validates every one.)"""


def _num(rec, key, optional=False):
    v = rec.get(key)
    if v is None and optional:
        return None
    if key not in rec:
        raise _Invalid(f"missing field '{key}'")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Invalid(f"field '{key}' must be a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise _Invalid(f"field '{key}' is not finite ({v})")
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
    _num(o, "bearing")
    d = _num(o, "distance", optional=True)
    if d is not None and d < 0:
        raise _Invalid(f"field 'distance' is negative ({d})")
    if "confidence" in o:
        c = _num(o, "confidence")
        if not 0 <= c <= 1:
            raise _Invalid(f"field 'confidence' must be in [0, 1], got {c}")


_REQUIRED = {
    "odometry": ("dx", "dy", "dtheta"),
    "truth": ("x", "y", "theta"),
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
    _num(rec, "t")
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
            v = _num(rec, key)
            if not (isinstance(v, int) and v > 0):
                raise _Invalid(f"field '{key}' must be a positive integer")
        if not isinstance(rec.get("data"), (bytes, bytearray)):
            raise _Invalid("field 'data' must be raw bytes (msgpack bin)")
        if len(rec["data"]) != rec["width"] * rec["height"] * 3:
            raise _Invalid(f"field 'data' has {len(rec['data'])} bytes, "
                           f"{rec['width']}x{rec['height']} YCbCr needs {rec['width'] * rec['height'] * 3}")
    elif kind == "scan":
        for key in ("angle_min", "angle_increment"):
            _num(rec, key)
        ranges, reflector = rec.get("ranges"), rec.get("reflector")
        if not isinstance(ranges, list) or not isinstance(reflector, list):
            raise _Invalid("fields 'ranges' and 'reflector' must be lists")
        if len(ranges) != len(reflector):
            raise _Invalid(f"{len(ranges)} ranges but {len(reflector)} reflector flags")
        for i, r in enumerate(ranges):
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not r >= 0:
                raise _Invalid(f"ranges[{i}] must be a number >= 0 (m), got {r!r}")
    elif kind == "stats":
        if not isinstance(rec.get("stats"), dict):
            raise _Invalid("field 'stats' must be a map")
    elif kind == "joints":
        joints = rec.get("joints")
        if not isinstance(joints, dict):
            raise _Invalid("field 'joints' must be a map of joint name to angle")
        for name in joints:
            try:
                _num(joints, name)
            except _Invalid as e:
                raise _Invalid(f"joints: {e}") from None
    for key in _REQUIRED.get(kind, ()):
        _num(rec, key)


def read_log(path):
    """Yield the validated records of the log at `path`.

    A truncated final record raises LogError after every complete record has been
    yielded, so callers keep what they computed."""
    try:
        f = open(path, "rb")
    except OSError as e:
        raise LogError(f"{path}: cannot open: {e.strerror}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=MAX_RECORD_BYTES, strict_map_key=False)
        index, end = 0, 0
        while True:
            try:
                rec = next(unpacker)
            except StopIteration:
                break
            except (ValueError, msgpack.UnpackException, TypeError) as e:
                raise LogError(f"{path}: record {index} at byte {end}: not valid msgpack ({type(e).__name__})") from None
            try:
                validate_record(rec, index)
            except LogError as e:
                raise LogError(f"{path}: {e}") from None
            end = unpacker.tell()
            yield rec
            index += 1
        if index == 0:
            raise LogError(f"{path}: empty log (no header)")
        if end < size:
            raise LogError(f"{path}: truncated: record {index} at byte {end} is incomplete ({size - end} bytes)")
