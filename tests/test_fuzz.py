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
