"""Issue 22: MCAP that Foxglove opens as it is. For a legged log, a vision log, a
runtime log and a laser log: every exported message validates against its channel's
JSON Schema (jsonschema), log times never decrease, Foxglove's well-known schemas
carry what the log holds, and an independent reader (npm's @mcap/core, under node)
reads every file with its CRCs checked."""

import base64
import json
import math
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from conftest import record_run
from onboard.logs.log_format import read_log
from onboard.resources import shipped_path
from tools.cli import main
from tools.commands.export_cmd import export
from tools.foxglove.schemas import SCHEMAS

JS = Path(__file__).resolve().parent / "js"
FOXGLOVE_TOPICS = {  # topic -> schema, for every log that has what it shows
    "/foxglove/scene": "foxglove.SceneUpdate", "/foxglove/estimate": "foxglove.PoseInFrame",
    "/foxglove/particles": "foxglove.PosesInFrame", "/foxglove/observations": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms", "/foxglove/truth": "foxglove.PoseInFrame",
}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("fox")
    out = {"legged": d / "legged.log", "vision": d / "vision.log", "runtime": d / "runtime.log",
           "laser": d / "laser.log"}
    assert main(["sim", "--seconds", "10", "--disturbance", "kidnap", "--every", "4", "--record",
                 str(out["legged"])]) == 0
    assert main(["sim", "--seconds", "1.5", "--camera", "frames", "--record", str(out["vision"])]) == 0
    record_run(["--hal", "sim://?seed=3&scenario=figure-8&disturbance=kidnap&every=4"], 240, out["runtime"])
    record_run(["--hal", f"sim://?map={shipped_path('maps', 'corridor.yaml')}&seed=1", "--task", "patrol"], 40,
               out["laser"])
    return out


@pytest.fixture(scope="module")
def exported(logs, tmp_path_factory):
    d = tmp_path_factory.mktemp("mcap")
    files = {}
    for name, log in logs.items():
        for encoding in ("json", "msgpack"):
            path = d / f"{name}-{encoding}.mcap"
            counts, reader, out = export(log, path, encoding)
            assert reader.warning is None and out.held == 0
            files[name, encoding] = path
    return files


def read_mcap(path):
    """[(topic, schema name, schema, log time, decoded message)], with the mcap package."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema"
            data = json.loads(message.data) if channel.message_encoding == "json" else \
                msgpack.unpackb(message.data, raw=False)
            out.append((channel.topic, schema.name, json.loads(schema.data), message.log_time, data))
    return out


@pytest.mark.parametrize("name", ["legged", "vision", "runtime", "laser"])
@pytest.mark.parametrize("encoding", ["json", "msgpack"])
def test_every_message_validates_against_its_schema_in_log_time_order(exported, name, encoding):
    from jsonschema import Draft202012Validator

    messages = read_mcap(exported[name, encoding])
    validators = {}
    for topic, schema_name, schema, _, data in messages:
        if topic not in validators:
            Draft202012Validator.check_schema(schema)
            validators[topic] = Draft202012Validator(schema)
        errors = list(validators[topic].iter_errors(data))
        assert not errors, f"{topic}: {errors[0].message}"
    times = [m[3] for m in messages]  # in file order, as written
    assert times == sorted(times) and len(times) > 100
    for topic, schema_name in FOXGLOVE_TOPICS.items():
        assert {m[1] for m in messages if m[0] == topic} == {schema_name}, topic
    own = {m[0] for m in messages if not m[0].startswith(("/foxglove/", "/tf"))}
    assert {"/odometry", "/truth", "/estimate"} <= own
    assert all(m[1].startswith("legged_mcl.") for m in messages if m[0] in own)


def test_schemas_tell_a_number_or_null_apart(exported):
    """The bug this replaces: /landmarks' distance was `number` while messages held null."""
    messages = read_mcap(exported["legged", "json"])
    schema = next(m[2] for m in messages if m[0] == "/landmarks")
    distance = schema["properties"]["observations"]["items"]["properties"]["distance"]
    assert set(distance["type"]) == {"number", "null"}
    assert any(o["distance"] is None for m in messages if m[0] == "/landmarks" for o in m[4]["observations"])


def test_foxglove_messages_carry_the_log(exported, logs, field):
    vision = read_mcap(exported["vision", "json"])
    frames = [r for r in read_log(logs["vision"]) if r["type"] == "frame"]
    images = [m[4] for m in vision if m[0] == "/foxglove/camera"]
    assert len(images) == len(frames) and images[0]["encoding"] == "rgb8"
    img = images[3]
    rgb = np.frombuffer(base64.b64decode(img["data"]), np.uint8).reshape(img["height"], img["width"], 3)
    from tools.frames import ycbcr_to_rgb

    ycc = np.frombuffer(frames[3]["data"], np.uint8).reshape(frames[3]["height"], frames[3]["width"], 3)
    assert np.array_equal(rgb, ycbcr_to_rgb(ycc)) and img["step"] == 3 * img["width"]
    children = {t["child_frame_id"] for m in vision if m[0] == "/tf" for t in m[4]["transforms"]}
    assert children == {"robot", "camera", "truth"}

    legged = read_mcap(exported["legged", "json"])
    est = [m[4] for m in legged if m[0] == "/estimate"]
    poses = [m[4] for m in legged if m[0] == "/foxglove/estimate"]
    assert len(poses) == len(est) == 300
    q = poses[100]["pose"]["orientation"]
    assert math.atan2(2 * q["w"] * q["z"], 1 - 2 * q["z"] ** 2) == pytest.approx(est[100]["theta"], abs=1e-9)
    assert poses[100]["pose"]["position"]["x"] == est[100]["x"] and poses[100]["frame_id"] == "field"
    scene = next(m[4] for m in legged if m[0] == "/foxglove/scene")
    assert sorted(t["text"] for t in scene["entities"][0]["texts"]) == sorted(str(lm.id) for lm in field.landmarks)
    assert len(scene["entities"][0]["cylinders"]) == len(field.landmarks) == 6
    logged = [m[4]["message"] for m in legged if m[0] == "/foxglove/log"]
    assert logged and all(s.startswith("disturbance: kidnap") for s in logged)
    rays = [m[4]["entities"][0] for m in legged if m[0] == "/foxglove/observations"]
    assert any(e["lines"] for e in rays) and all(e["frame_id"] == "robot" for e in rays)

    laser = read_mcap(exported["laser", "json"])
    scans = [r for r in read_log(logs["laser"]) if r["type"] == "scan"]
    fscans = [m[4] for m in laser if m[0] == "/foxglove/scan"]
    assert len(fscans) == len(scans) and len(fscans[0]["ranges"]) == len(scans[0]["ranges"])
    assert fscans[0]["end_angle"] == pytest.approx(scans[0]["angle_min"] + scans[0]["angle_increment"]
                                                   * (len(scans[0]["ranges"]) - 1))
    world = next(m[4] for m in laser if m[0] == "/foxglove/scene")["entities"][0]
    assert len(world["cubes"]) > 10 and len(world["cylinders"]) == len(world["texts"]) > 0  # walls, markers
    assert {"laser"} <= {t["child_frame_id"] for m in laser if m[0] == "/tf" for t in m[4]["transforms"]}


def test_a_clock_that_steps_back_is_held_and_counted(tmp_path, capsys):
    from onboard.logs.log_format import LogWriter

    log = tmp_path / "back.log"
    with LogWriter(log) as w:
        w.write({"type": "header", "t": 0.0, "version": 1, "field": "paper"})
        for t in (0.0, 1.0, 0.5, 2.0):
            w.write({"type": "odometry", "t": t, "dx": 0.01, "dy": 0.0, "dtheta": 0.0})
    assert main(["export", str(log), "--mcap", str(tmp_path / "b.mcap"), "--no-estimate"]) == 0
    assert "1 messages were older" in capsys.readouterr().out
    times = [m[3] for m in read_mcap(tmp_path / "b.mcap") if m[0] == "/odometry"]
    assert times == [0, 1_000_000_000, 1_000_000_000, 2_000_000_000]


def _sdk_fields():
    """Each Foxglove message class's keyword fields, from the foxglove-sdk's own type stubs."""
    foxglove = pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install -e '.[tools]')")
    stub = Path(foxglove.__file__).parent / "_foxglove_py" / "messages.pyi"
    if not stub.exists():
        pytest.skip(f"{stub}: no type stubs in this foxglove-sdk")
    fields = {}
    for name, args in re.findall(r"\nclass (\w+):.*?def __new__\(\s*cls,(.*?)\) -> ", stub.read_text(), re.S):
        fields[name] = {a.split(":")[0].strip().lstrip("*") for a in args.split(",") if ":" in a}
    return fields


def test_our_schemas_name_the_sdk_fields():
    """Every property of every schema here is a field of the SDK's class of that name (and
    every field of the top-level messages is described)."""
    sdk = _sdk_fields()

    def check(schema):
        title = schema.get("title", "")
        if title.startswith("foxglove.") and "properties" in schema:
            cls = title.split(".", 1)[1]
            assert set(schema["properties"]) == sdk[cls], cls
        for sub in schema.get("properties", {}).values():
            check(sub)
        if "items" in schema:
            check(schema["items"])

    for schema in SCHEMAS.values():
        check(schema)


def _node_reader():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the independent MCAP reader (npm's @mcap/core) needs it")
    if not (JS / "node_modules" / "@mcap" / "core").exists():
        pytest.skip(f"@mcap/core is not installed: npm ci --prefix {JS} (.ci/run does it)")
    return node


def _read_with_node(path):
    node = _node_reader()
    res = subprocess.run([node, str(JS / "check_mcap.mjs"), str(path)], capture_output=True, text=True, timeout=120)
    return res


@pytest.mark.parametrize("name", ["legged", "vision", "runtime", "laser"])
def test_an_independent_reader_reads_every_file_with_crcs_checked(exported, name):
    for encoding in ("json", "msgpack"):
        path = exported[name, encoding]
        res = _read_with_node(path)
        assert res.returncode == 0, res.stderr
        got = json.loads(res.stdout)
        mine = read_mcap(path)
        assert got["ordered"] and got["ended"] and got["messages"] == len(mine)
        for topic, schema_name in FOXGLOVE_TOPICS.items():
            assert got["topics"][topic] == {"schema": schema_name, "schemaEncoding": "jsonschema",
                                            "messageEncoding": "json"}


def test_the_independent_reader_notices_a_damaged_chunk(exported, tmp_path):
    data = bytearray(exported["legged", "json"].read_bytes())
    data[len(data) // 3] ^= 0xFF  # a byte inside a chunk: its CRC no longer matches
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    res = _read_with_node(bad)
    assert res.returncode != 0 and ("crc" in res.stderr.lower() or "error" in res.stderr.lower())


def test_the_shipped_layout_is_the_sdks_and_names_exported_topics(exported):
    """docs/foxglove-layout.json is what tools.foxglove.layout builds with the SDK's layout
    types, and every topic it names is one an export of a log writes."""
    pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install -e '.[tools]')")
    from tools.foxglove.layout import layout

    shipped = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json").read_text())
    assert shipped == layout()
    text = json.dumps(shipped)
    named = set(re.findall(r'"(/[a-z/]+)', text)) | {p.split(".")[0] for p in re.findall(r'"value": "(/[a-z/._]+)', text)}
    written = {m[0] for name in ("vision", "runtime", "laser") for m in read_mcap(exported[name, "json"])}
    assert named and named <= written, named - written


def test_safety_state_changes_and_disturbances_reach_the_log_panel(tmp_path):
    """/foxglove/log: one line per change of `stats`' safety_state (not per stats record),
    and one per disturbance; a state that is not one is no line."""
    from onboard.logs.log_format import LogWriter

    log = tmp_path / "safety.log"
    with LogWriter(log) as w:
        w.write({"type": "header", "t": 0.0, "version": 1, "field": "paper"})
        for k, state in enumerate([0, 1, 1, "lifted", 2, 0]):
            w.write({"type": "stats", "t": float(k), "stats": {"safety_state": state}})
        w.write({"type": "disturbance", "t": 6.0, "kind": "kidnap"})
    export(log, tmp_path / "s.mcap", estimate=False)
    lines = [(m[3], m[4]["level"], m[4]["message"]) for m in read_mcap(tmp_path / "s.mcap") if m[0] == "/foxglove/log"]
    assert lines == [(1_000_000_000, 3, "safety: fallen"), (4_000_000_000, 3, "safety: lifted"),
                     (5_000_000_000, 2, "safety: ok"), (6_000_000_000, 3, "disturbance: kidnap")]


def test_a_runtime_recording_is_stamped_with_the_wall_clock_of_its_start(logs, exported):
    """The header records the wall clock at loop time 0, and the export stamps every
    message with it: Foxglove shows the day the run happened, and runs line up."""
    header = next(read_log(logs["runtime"]))
    start = header["wall_clock"]["unix"]
    assert abs(start - time.time()) < 24 * 3600 and header["wall_clock"]["utc"].endswith("Z")
    times = [m[3] for m in read_mcap(exported["runtime", "json"])]
    assert min(times) >= int(start * 1e9) and max(times) <= int((start + 8.0 + 1) * 1e9)
    stamped = [m[4]["timestamp"]["sec"] for m in read_mcap(exported["runtime", "json"]) if m[0] == "/foxglove/estimate"]
    assert stamped and all(abs(s - start) < 10 for s in stamped)
    # a simulator's log without a runtime's header stays in loop seconds (said in docs/log-format.md)
    assert "wall_clock" not in next(read_log(logs["legged"]))


def test_export_of_an_import_without_a_map_and_the_overwrite_rule(tmp_path, logs, capsys):
    """`--no-estimate` on an imported laser log that names no map failed with `.: cannot
    read: is a directory`; `--map` was asked for and refused; a second export over a file,
    or two at once, both said "wrote"."""
    from tools.common import shared_data

    carmen = shared_data("carmen")
    if carmen is not None:
        log = tmp_path / "aces.log"
        assert main(["import", "carmen", str(carmen / "aces-corrected.log.gz"), "--out", str(log)]) == 0
        assert main(["export", str(log), "--mcap", str(tmp_path / "a.mcap"), "--no-estimate"]) == 0
        assert main(["export", str(log), "--mcap", str(tmp_path / "b.mcap")]) == 2
        assert "give --map" in capsys.readouterr().err
    out = tmp_path / "legged.mcap"
    assert main(["export", str(logs["legged"]), "--mcap", str(out), "--map", "corridor"]) == 2
    assert "is for a laser robot's log" in capsys.readouterr().err and not out.exists()
    assert main(["export", str(logs["legged"]), "--mcap", str(out), "--no-estimate"]) == 0
    before = out.read_bytes()
    assert main(["export", str(logs["legged"]), "--mcap", str(out), "--no-estimate"]) == 2
    assert "exists; give --force" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["export", str(logs["legged"]), "--mcap", str(out), "--no-estimate", "--force"]) == 0
    # two at once onto one new file: one writes it, the other says so
    new = tmp_path / "race.mcap"
    procs = [subprocess.Popen([sys.executable, "-m", "tools.cli", "export", str(logs["legged"]), "--mcap", str(new),
                               "--no-estimate"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [(p.wait(timeout=120), p.stdout.read(), p.stderr.read()) for p in procs]
    assert sorted(code for code, _, _ in results) == [0, 2], results
    assert sum("wrote" in o for _, o, _ in results) == 1
    assert any("meanwhile" in e or "exists" in e for _, _, e in results)
