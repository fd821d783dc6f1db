"""Issue 9: every parser of outside input, fed random and mutated input; only the
documented error types may come out (ConfigError / LogError for files,
ValueError for wire messages), never a traceback of another kind, never a
memory blow-up from a hostile length field. (Serial frames and S300 telegrams
are fuzzed in test_serial.py and test_sicks300.py.)"""

import shutil
import tempfile
from conftest import driver_of
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.errors import ConfigError, LogError

ROOT = Path(__file__).resolve().parents[1]
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _mutate(data: bytes, edits):
    b = bytearray(data)
    for pos, value, kind in edits:
        if not b:
            break
        k = pos % len(b)
        if kind == 0:
            b[k] = value
        elif kind == 1:
            del b[k]
        else:
            b.insert(k, value)
    return bytes(b)


EDITS = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255), st.integers(0, 2)), min_size=1, max_size=8)


def _scratch(name, data):
    d = Path(tempfile.mkdtemp(prefix="fuzz-"))
    p = d / name
    p.write_bytes(data)
    return d, p


@pytest.mark.parametrize("loader, source", [
    ("robot", ROOT / "onboard" / "data" / "configs" / "ers7.toml"),
    ("robot", ROOT / "onboard" / "data" / "configs" / "pma0.toml"),
    ("field", ROOT / "onboard" / "data" / "fields" / "paper.toml"),
])
@FUZZ
@given(edits=EDITS)
def test_mutated_toml_files_are_config_errors(loader, source, edits):
    from onboard.runtime.config import load_robot_config
    from onboard.landmarks.field import load_field

    d, p = _scratch("x.toml", _mutate(source.read_bytes(), edits))
    try:
        (load_robot_config if loader == "robot" else load_field)(p)
    except ConfigError as e:
        assert "\n" not in str(e)
    finally:
        shutil.rmtree(d)


@FUZZ
@given(text=st.text(max_size=300))
def test_random_calibration_files_are_config_errors(text):
    from onboard.landmarks.distance_correction import load_calibration

    d, p = _scratch("cal.toml", text.encode("utf-8", "replace"))
    try:
        load_calibration(p)
    except ConfigError:
        pass
    finally:
        shutil.rmtree(d)


@FUZZ
@given(edits=EDITS)
def test_mutated_maps_are_config_errors(edits):
    from onboard.laser.occupancy_map import load_map

    d = Path(tempfile.mkdtemp(prefix="fuzz-"))
    try:
        (d / "m.yaml").write_bytes(_mutate((ROOT / "onboard" / "data" / "maps" / "corridor.yaml").read_bytes(), edits))
        (d / "corridor.pgm").write_bytes(_mutate((ROOT / "onboard" / "data" / "maps" / "corridor.pgm").read_bytes(), edits))
        try:
            load_map(d / "m.yaml", cache=False)
        except ConfigError:
            pass
    finally:
        shutil.rmtree(d)


def _small_png():
    import struct
    import zlib

    rows = b"".join(bytes([k % 5]) + bytes((7 * k + 3 * c) % 256 for c in range(12)) for k in range(9))

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 4, 9, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


@FUZZ
@given(edits=EDITS, crc_fixed=st.booleans())
def test_mutated_png_maps_are_config_errors(edits, crc_fixed):
    """A damaged PNG is a one-line ConfigError (with the CRCs recomputed, the damage reaches
    the decoder: zlib, the filters, the sizes)."""
    import struct
    import zlib

    from onboard.laser.map_files import read_png

    data = bytearray(_mutate(_small_png(), edits))
    if crc_fixed:  # rewrite every CRC it can find, so the parser gets past them
        pos = 8
        while pos + 12 <= len(data):
            (length,) = struct.unpack(">I", data[pos:pos + 4])
            if pos + 12 + length > len(data):
                break
            data[pos + 8 + length:pos + 12 + length] = struct.pack(">I", zlib.crc32(bytes(data[pos + 4:pos + 8 + length])))
            pos += 12 + length
    try:
        shade, alpha = read_png(bytes(data), "m.png")
        assert shade.ndim == 2 and np.isfinite(shade).all()
    except ConfigError as e:
        assert "\n" not in str(e)


@FUZZ
@given(text=st.text(max_size=400))
def test_random_map_yaml_is_parsed_or_refused_in_one_line(text):
    from onboard.laser.map_files import read_map_yaml

    d, p = _scratch("m.yaml", text.encode("utf-8", "replace"))
    try:
        read_map_yaml(p)
    except ConfigError as e:
        assert "\n" not in str(e)
    finally:
        shutil.rmtree(d)


CARMEN = ("PARAM robot_frontlaser_offset 0.1 h 0\nODOM 0 0 0 0 0 0 0.1 h 0.1\nODOM 0.2 0 0.1 0 0 0 0.5 h 0.5\n"
          "FLASER 3 1.0 2.0 50 0.2 0 0.1 0.2 0 0.1 0.5 h 0.5\nODOM 0.2 0 0.1 0 0 0 0 h 0\n"
          "ROBOTLASER1 0 -1.57 3.14 1.57 8 0.01 0 3 1 2 8 0 0.3 0 0 0.2 0 0 0 0 0 0 0 0.9 h 0.9\n")


@FUZZ
@given(edits=EDITS)
def test_mutated_carmen_logs_import_or_are_one_line_errors(edits):
    from tools.importers.carmen import CarmenError, read_carmen

    d, p = _scratch("c.log", _mutate(CARMEN.encode(), edits))
    try:
        imp = read_carmen(p)
        times = [r["t"] for r in imp.records]
        assert times == sorted(times)
    except CarmenError as e:
        assert "\n" not in str(e)
    finally:
        shutil.rmtree(d)


def _good_log():
    from hal.sim.scenarios import simulate
    from onboard.landmarks.field import load_field

    packer = msgpack.Packer(use_bin_type=True)
    return b"".join(packer.pack(r) for r in simulate(load_field(), "figure-8", 1.0, seed=1))


GOOD_LOG = None


@FUZZ
@given(edits=EDITS)
def test_mutated_logs_read_to_the_damage_then_stop_with_a_log_error(edits):
    from onboard.logs.log_format import read_log

    global GOOD_LOG
    GOOD_LOG = GOOD_LOG or _good_log()
    d, p = _scratch("x.log", _mutate(GOOD_LOG, edits))
    try:
        for _ in read_log(p):
            pass
    except LogError as e:
        assert "\n" not in str(e)
    finally:
        shutil.rmtree(d)


def test_a_hostile_length_field_is_refused_not_allocated(tmp_path):
    """A record claiming a 4 GiB string: refused by the size limit."""
    from onboard.logs.log_format import read_log

    header = msgpack.packb({"type": "header", "t": 0.0, "version": 1, "field": "paper"})
    (tmp_path / "h.log").write_bytes(header + b"\xdb\xff\xff\xff\xff" + b"x" * 100)
    with pytest.raises(LogError):
        list(read_log(tmp_path / "h.log"))


@FUZZ
@given(frames=st.lists(st.binary(max_size=200), max_size=4))
def test_telemetry_messages_decode_or_are_value_errors(frames):
    from onboard.runtime.telemetry import decode

    try:
        decode(frames)
    except ValueError:
        pass


@given(data=st.binary(max_size=300))
@settings(max_examples=300, deadline=None)
def test_safe_unpack_only_raises_value_error(data):
    from onboard.safe_msgpack import unpack

    try:
        unpack(data, 256)
    except ValueError:
        pass


def test_safe_unpack_refuses_claims_beyond_its_limit():
    from onboard.safe_msgpack import unpack

    with pytest.raises(ValueError):
        unpack(b"\xdd\xff\xff\xff\xff", 1024)  # an array of 4 billion elements, in 5 bytes
    with pytest.raises(ValueError, match="more than"):
        unpack(b"\x00" * 2000, 1024)


@FUZZ
@given(record=st.dictionaries(st.sampled_from(["type", "t", "dx", "dy", "dtheta", "observations", "ranges",
                                               "reflector", "angle_min", "angle_increment", "joints", "x"]),
                              st.one_of(st.none(), st.booleans(), st.floats(), st.text(max_size=5),
                                        st.lists(st.one_of(st.floats(), st.integers(), st.text(max_size=3)),
                                                 max_size=5)),
                              max_size=8))
def test_the_runtime_never_crashes_on_any_record(record):
    """Whatever a backend delivers, the loop counts it and goes on."""
    from onboard.behaviour.behaviour import BehaviourConfig
    from onboard.landmarks.config import FilterConfig
    from onboard.runtime.config import RuntimeConfig
    from onboard.landmarks.field import load_field
    from onboard.landmarks.localizer import Localizer
    from onboard.runtime.loop import Runtime
    from hal.base import Backend

    class One(Backend):
        def poll(self):
            return [record, {**record, "type": "landmarks"}, {**record, "type": "scan"}]

    field = load_field()
    rt = Runtime(One(), driver_of(Localizer(field, FilterConfig(particles=50), seed=0)), RuntimeConfig(telemetry=""),
                 BehaviourConfig(), clock=lambda: 0.0, sleep=lambda s: None)
    rt.run(cycles=2)
    assert rt.cycles == 2


@FUZZ
@given(request=st.dictionaries(st.sampled_from(["cmd", "x", "y", "theta", "condition", "name"]),
                               st.one_of(st.sampled_from(["set_pose", "relocalize", "set_condition", "record_stop",
                                                          "status", "none", "all"]),
                                         st.floats(), st.integers(), st.none(), st.lists(st.integers(), max_size=2)),
                               max_size=6))
def test_control_requests_are_answered_or_refused(request):
    """What the control channel's handler does with any request: a reply, or one
    of the errors the server turns into {"ok": false} (record_start is left out:
    it writes files)."""
    from onboard.behaviour.behaviour import BehaviourConfig
    from onboard.landmarks.config import FilterConfig
    from onboard.runtime.config import RuntimeConfig
    from onboard.runtime.control import REFUSED
    from onboard.landmarks.field import load_field
    from onboard.landmarks.localizer import Localizer
    from onboard.runtime.loop import Runtime
    from hal.base import Backend

    class Idle(Backend):
        def poll(self):
            return []

    rt = Runtime(Idle(), driver_of(Localizer(load_field(), FilterConfig(particles=20), seed=0)), RuntimeConfig(telemetry=""),
                 BehaviourConfig(), clock=lambda: 0.0, sleep=lambda s: None)
    if request.get("cmd") == "record_start":
        return
    try:
        reply = rt._command(request)
        assert reply["ok"] is True
    except REFUSED:  # what the server answers {"ok": false} to
        pass


LUT_TABLE = None


def _lookup_table_bytes():
    global LUT_TABLE
    if LUT_TABLE is None:
        import numpy as np

        from onboard.vision.colour_table import LookupTable

        lut = np.random.default_rng(3).integers(0, 4, (64, 64, 64), dtype=np.uint8)
        LUT_TABLE = LookupTable(["pink", "yellow", "green"], lut, bits=6).to_bytes()
    return LUT_TABLE


@FUZZ
@given(EDITS)
def test_mutated_lookup_tables_are_config_errors(edits):
    """A lookup table's file (msgpack around zlib) mutated: a table, or one line naming it."""
    from onboard.vision.colour_table import colour_table_from_bytes

    try:
        table = colour_table_from_bytes(_mutate(_lookup_table_bytes(), edits), "t.msgpack")
    except ConfigError:
        return
    assert table.segment(__import__("numpy").zeros((2, 2, 3), "uint8")).shape == (2, 2)


@FUZZ
@given(st.dictionaries(st.sampled_from(["coefficients", "valid_range", "beacon", "goal", "x"]),
                       st.one_of(st.floats(allow_nan=True), st.lists(st.floats(-10, 10), max_size=5),
                                 st.dictionaries(st.sampled_from(["coefficients", "valid_range"]),
                                                 st.lists(st.floats(-10, 10), max_size=5)), st.text(max_size=3)),
                       max_size=4))
def test_random_per_kind_calibration_tables_are_config_errors(table):
    from onboard.landmarks.distance_correction import calibration_from_dict

    try:
        cal = calibration_from_dict({"calibration": table}, "cal.toml")
    except ConfigError:
        return
    import numpy as np

    y, _ = cal.correct(np.linspace(0.3, 6, 20), np.array(["beacon", "goal"] * 10))
    assert np.isfinite(y).all()


@FUZZ
@given(st.dictionaries(st.sampled_from(["forward_scale", "sideways_scale", "turn_scale", "turn_per_metre", "lag"]),
                       st.one_of(st.floats(allow_nan=True), st.integers(-5, 5), st.text(max_size=3), st.booleans()),
                       max_size=5))
def test_random_odometry_tables_are_config_errors(table):
    import math

    from onboard.runtime.odometry_calibration import odometry_from_dict

    try:
        cal = odometry_from_dict(table, "odom.toml")
    except ConfigError:
        return
    assert all(math.isfinite(v) for v in cal.apply(0.01, -0.02, 0.03))


@FUZZ
@given(st.binary(max_size=300))
def test_random_manifests_are_deploy_errors(data):
    from onboard.deploy.manifest import MANIFEST, read_manifest
    from onboard.errors import DeployError

    folder = Path(tempfile.mkdtemp())
    try:
        (folder / MANIFEST).write_bytes(data)
        with pytest.raises(DeployError):
            read_manifest(folder)
    finally:
        shutil.rmtree(folder)


@FUZZ
@given(st.binary(max_size=400), st.sampled_from([".png", ".ppm", ".yuv"]))
def test_random_frame_files_are_one_line_errors(data, suffix):
    from onboard.errors import LeggedMclError
    from tools.frames import read_frame

    folder = Path(tempfile.mkdtemp())
    try:
        path = folder / f"frame{suffix}"
        path.write_bytes(data)
        try:
            frame = read_frame(path)
        except LeggedMclError as e:
            assert "\n" not in str(e) and str(path) in str(e)
            return
        assert frame.dtype.name == "uint8" and frame.ndim == 3
    finally:
        shutil.rmtree(folder)


_STATE_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                          st.text(max_size=8), st.binary(max_size=64), st.lists(st.floats(), max_size=16),
                          st.dictionaries(st.text(max_size=8), st.integers() | st.text(max_size=40), max_size=6))


_RNG_CHANGES = st.dictionaries(st.sampled_from(["bit_generator", "state", "inc", "has_uint32", "uinteger"]),
                               _STATE_VALUES | st.just("PCG64") | st.just("f" * 40), max_size=5)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["n", "pose", "p", "rng", "fit", "agreement", "quiet_frames", "w",
                                        "estimate", "marker_fit", "travel", "turn"]), _STATE_VALUES, max_size=9),
       _RNG_CHANGES, st.booleans())
def test_a_particle_snapshot_from_a_file_never_crashes_the_localizer(changes, rng_changes, laser):
    """`particles` records come from log files: a replay restores them. Garbage is refused
    with a ValueError naming the field, and the set stays as it was and finite."""
    import numpy as np

    from onboard.landmarks.config import FilterConfig
    from onboard.landmarks.field import load_field
    from onboard.landmarks.localizer import Localizer

    if laser:
        loc = _corridor_localizer()
    else:
        loc = Localizer(load_field(), FilterConfig(particles=50), seed=1)
    state = {**loc.state(), **changes}
    if rng_changes and isinstance(state.get("rng"), dict):
        state["rng"] = {**state["rng"], **rng_changes}
    before = loc.pf.pose.copy()
    try:
        loc.restore(state)
    except ValueError:
        assert np.array_equal(loc.pf.pose, before)
    assert np.isfinite(loc.pf.pose).all() and np.isfinite(loc.pf.p).all()
    e = loc.estimate()
    assert all(np.isfinite([e.x, e.y, e.theta]))


_CORRIDOR = []


def _corridor_localizer():
    """A laser localizer on the shipped corridor map (the map loaded once)."""
    from onboard.laser.config import ScanFilterConfig
    from onboard.laser.occupancy_map import load_map
    from onboard.laser.scan_localizer import ScanLocalizer
    from onboard.resources import shipped_path

    if not _CORRIDOR:
        _CORRIDOR.append(load_map(shipped_path("maps", "corridor.yaml")))
    return ScanLocalizer(_CORRIDOR[0], ScanFilterConfig(particles=60), seed=1)
