"""Vision on real ERS-7 data (../shared/data/aibo: Tekkotsu's lab frames, rUNSWift 2005's
colour tables and pixels): no landmark where there is none, tables that agree with a
real team's, the frames read from files."""

import json

import numpy as np
import pytest

from calib.colours import RUNSWIFT_CLASSES, import_runswift, learn_lookup
from onboard.landmarks.field import load_field
from onboard.vision.colour_table import load_colour_table
from onboard.vision.config import SCANS, VisionConfig
from onboard.vision.detector import SIM_COLOUR_TABLE, Vision
from tools.cli import main
from tools.common import shared_data
from tools.frames import read_frame, rgb_to_ycbcr, ycbcr_to_rgb

DATA = shared_data("aibo") if shared_data("aibo") and (shared_data("aibo") / "cluster.txt").exists() else None
pytestmark = pytest.mark.skipif(DATA is None, reason="the real ERS-7 data (../shared/data/aibo) is not here")
AGREEMENT_CLASSES = ("blue", "yellow", "pink", "orange", "field-green", "white")


def _frames():
    return sorted(DATA.glob("*.png"))


def _tables():
    """Every table a robot might run on these frames: ours, rUNSWift's two, one learned from rUNSWift's pixels."""
    out = {"shipped (simulator)": load_colour_table(SIM_COLOUR_TABLE)}
    for name in ("tightnnmc.cal", "loosennmc.cal"):
        out[f"rUNSWift {name}"] = import_runswift((DATA / name).read_bytes())
    pixels, codes = _runswift_pixels("tightnnmc.cal")
    names = ["green" if n == "field-green" else n for n in RUNSWIFT_CLASSES]  # the field's colour by our name
    learned = learn_lookup(pixels, codes, names)
    out["learned from rUNSWift's pixels"] = learned
    return out


def _runswift_pixels(cal_name):
    """cluster.txt's pixels (Y, Cb, Cr) labelled by a rUNSWift table's class codes (-1: unclassified)."""
    d = np.loadtxt(DATA / "cluster.txt", delimiter=",", skiprows=1).astype(np.uint8)
    cal = np.frombuffer((DATA / cal_name).read_bytes(), np.uint8).reshape(128, 128, 128)
    y, u, v = d[:, 0], d[:, 1], d[:, 2]  # rUNSWift's U is Cr, V is Cb
    raw = cal[y >> 1, u >> 1, v >> 1]
    code = (raw & 0xEF).astype(int)
    code[(raw == 127) | (code >= len(RUNSWIFT_CLASSES))] = -1
    return np.stack([y, v, u], 1), code


@pytest.mark.parametrize("scan", SCANS)
def test_no_field_landmark_on_the_real_lab_frames(scan):
    """Before: a blue goal at 2.36 m, yellow goals at 2.46 and 8.9 m, a pink-over-yellow beacon.
    Nothing, whether vision scans its grid (the robot's default) or every pixel."""
    field = load_field()
    frames = _frames()
    assert len(frames) >= 2
    for name, table in _tables().items():
        vision = Vision(field, table, cfg=VisionConfig(scan=scan))
        for path in frames:
            frame = read_frame(path)
            for pan, tilt in ((0.0, 0.0), (0.0, 0.3), (0.0, -0.2)):  # the head angles at capture are not known
                found = vision.observe(frame, pan, tilt)
                assert found == [], (name, path.name, pan, tilt, found)
        assert sum(vision.rejected.values()) > 0 or name.startswith("shipped")  # look-alikes were seen and refused


def test_a_learned_table_agrees_with_runswifts_on_held_out_pixels():
    pixels, codes = _runswift_pixels("tightnnmc.cal")
    keep = codes >= 0
    names = list(RUNSWIFT_CLASSES)
    agreement = {}
    for seed in (0, 1, 2):
        order = np.random.default_rng(seed).permutation(len(codes))
        train, test = order[: len(order) // 2], order[len(order) // 2:]
        train, test = train[keep[train]], test[keep[test]]
        table = learn_lookup(pixels[train], codes[train], names)
        got = np.array(table.classes)[table.segment(pixels[test].reshape(-1, 1, 3)).reshape(-1)]
        truth = np.array(names)[codes[test]]
        for c in AGREEMENT_CLASSES:
            mine = truth == c
            assert mine.sum() > 200, c
            agreement[(seed, c)] = float(np.mean(got[mine] == c))
    assert min(agreement.values()) >= 0.95, agreement  # measured: 0.956 at worst over 6 splits


def test_the_imported_cal_reproduces_runswifts_classes_exactly():
    raw = (DATA / "tightnnmc.cal").read_bytes()
    table = import_runswift(raw)
    cal = np.frombuffer(raw, np.uint8).reshape(128, 128, 128)
    y, cb, cr = np.meshgrid(np.arange(128), np.arange(128), np.arange(128), indexing="ij")
    colours = (np.stack([y, cb, cr], -1) * 2).astype(np.uint8).reshape(-1, 1, 3)  # one colour in every cell
    got = np.array(table.classes)[table.segment(colours).reshape(-1)]
    code = cal[y.reshape(-1), cr.reshape(-1), cb.reshape(-1)]  # rUNSWift: [Y][U = Cr][V = Cb]
    masked = code & 0xEF
    want = np.array([*RUNSWIFT_CLASSES, *["unknown"] * (256 - len(RUNSWIFT_CLASSES))], dtype=object)[masked]
    want[(code == 127) | (masked == RUNSWIFT_CLASSES.index("unassigned"))] = "unknown"
    want = np.where(want == "field-green", "green", want)
    assert np.array_equal(got, want.astype(str))
    mapped = import_runswift(raw, {"pink": "pink", "field-green": "green"})
    assert mapped.classes == ["unknown", "pink", "green"]


def test_the_vision_command_reads_frames_as_the_robot_has_them(tmp_path, capsys):
    frames = [str(p) for p in _frames()]
    assert main(["vision", *frames, "--table", str(DATA / "tightnnmc.cal"), "--json",
                 "--segmented", str(tmp_path / "seg")]) == 0
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert [ln["frame"] for ln in lines] == frames and all(ln["detections"] == [] for ln in lines)
    assert len(list((tmp_path / "seg").glob("*.segmented.png"))) == len(frames)
    # the same frame as an ordinary RGB image, and as the robot's raw YCbCr bytes
    frame = read_frame(frames[0])
    from PIL import Image

    Image.fromarray(ycbcr_to_rgb(frame)).save(tmp_path / "rgb.ppm")
    again = read_frame(tmp_path / "rgb.ppm", pixels="rgb")
    assert np.abs(again.astype(int) - frame.astype(int)).max() <= 3  # the round trip through RGB
    (tmp_path / "raw.yuv").write_bytes(frame.tobytes())
    assert np.array_equal(read_frame(tmp_path / "raw.yuv"), frame)
    assert main(["vision", str(tmp_path / "rgb.ppm"), "--pixels", "rgb", "--table", str(DATA / "tightnnmc.cal")]) == 0
    assert "no landmark" in capsys.readouterr().out
    (tmp_path / "short.yuv").write_bytes(b"\0" * 100)
    assert main(["vision", str(tmp_path / "short.yuv")]) == 2
    assert "has 99840 bytes, this one 100" in capsys.readouterr().err


def test_calib_colors_imports_and_learns_runswift_tables(tmp_path, capsys):
    out = tmp_path / "rs.msgpack"
    assert main(["calib", "colors", "--import-runswift", str(DATA / "tightnnmc.cal"), "--map",
                 "pink=pink,yellow=yellow,blue=blue,field-green=green,white=white,orange=orange", "--out", str(out)]) == 0
    table = load_colour_table(out)
    assert table.classes == ["unknown", "pink", "yellow", "blue", "green", "white", "orange"]
    assert out.stat().st_size < 200_000  # compressed: 2 MB in memory
    pixels, codes = _runswift_pixels("tightnnmc.cal")
    csv = tmp_path / "pixels.csv"
    rows = ["y,cb,cr,class"] + [f"{p[0]},{p[1]},{p[2]},{RUNSWIFT_CLASSES[c]}" for p, c in zip(pixels, codes) if c >= 0]
    csv.write_text("\n".join(rows[:20001]) + "\n")
    assert main(["calib", "colors", "--pixels", str(csv), "--out", str(tmp_path / "learned.msgpack")]) == 0
    assert "lookup table" in capsys.readouterr().out
    assert main(["calib", "colors", "--import-runswift", str(csv), "--out", str(tmp_path / "x.msgpack")]) == 2
    assert "a rUNSWift .cal table has 2097152 (128^3)" in capsys.readouterr().err
    assert main(["calib", "colors", "--import-runswift", str(DATA / "tightnnmc.cal"), "--map", "violet=pink",
                 "--out", str(tmp_path / "x.msgpack")]) == 2


def test_rgb_conversion_is_jpegs():
    assert rgb_to_ycbcr(np.array([[255, 255, 255]], np.uint8)).tolist() == [[255, 128, 128]]
    assert rgb_to_ycbcr(np.array([[255, 0, 0]], np.uint8)).tolist() == [[76, 85, 255]]
