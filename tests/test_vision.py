"""Vision on rendered frames: segmentation, blobs, recognition, geometry, the
distance bias and its calibration; corrupted frames never crash it."""

import math

import msgpack
import numpy as np
import pytest

from calib.fit import fit_polynomial
from hal.sim.render import POLE_HEIGHT, SIM_TABLE_BITS, Renderer, sim_colour_table
from onboard.vision.blobs import blobs
from onboard.vision.camera import CameraModel, bearing_elevation, project
from onboard.vision.colour_table import ColourTable, load_colour_table
from onboard.errors import ConfigError
from onboard.vision.detector import SIM_COLOUR_TABLE, FrameError, Vision

CAM = CameraModel()


@pytest.fixture(scope="module")
def rendered(field):
    """(pose, pan, frame) at 300 random poses on the field, head at random pan."""
    r = Renderer(field, CAM)
    rng = np.random.default_rng(2024)
    out = []
    for _ in range(300):
        pose = (rng.uniform(-2.0, 2.0), rng.uniform(-1.3, 1.3), rng.uniform(-math.pi, math.pi))
        pan = rng.uniform(-1.3, 1.3)
        out.append((pose, pan, r.frame(pose, pan, 0.0, rng)))
    return out


def _truth(field, lm, pose):
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    bx, by = c * (lm.x - x) + s * (lm.y - y), -s * (lm.x - x) + c * (lm.y - y)
    return bx, by, math.hypot(bx, by), math.atan2(by, bx)


def _fully_in_view(lm, bx, by, d, pan):
    z0, z1 = (POLE_HEIGHT, POLE_HEIGHT + lm.height) if lm.kind == "beacon" else (0.0, lm.height)
    px, py = -by / d, bx / d
    pts = np.array([[bx + px * w, by + py * w, z] for w in (-lm.width / 2, lm.width / 2) for z in (z0, z1)]).T
    u, v, depth = project(CAM, pts, pan, 0.0)
    return bool(np.all(depth > 0) and np.all((u > 0) & (u < CAM.width) & (v > 0) & (v < CAM.height)))


def test_camera_model_round_trip():
    pts = np.array([[2.0, 0.5, 0.1], [1.0, -0.3, 0.3], [3.0, 0.0, 0.2]]).T
    for pan, tilt in ((0.0, 0.0), (0.6, 0.2), (-1.0, -0.1)):
        u, v, depth = project(CAM, pts, pan, tilt)
        assert np.all(depth > 0)
        b, e = bearing_elevation(CAM, u, v, pan, tilt)
        from onboard.vision.camera import camera_position

        rel = pts - camera_position(CAM, pan, tilt)[:, None]
        np.testing.assert_allclose(b, np.arctan2(rel[1], rel[0]), atol=1e-9)
        np.testing.assert_allclose(e, np.arctan2(rel[2], np.hypot(rel[0], rel[1])), atol=1e-9)


def test_detection_rate_bearing_and_false_detections(field, rendered):
    """The issue's figures: median bearing error under 1 deg, over 95 % of the landmarks
    fully in view and nearer than 4 m detected, false detections in under 1 % of frames."""
    vision = Vision(field, sim_colour_table(), CAM)
    in_view = detected = false_frames = 0
    bearing_errors = []
    for pose, pan, frame in rendered:
        obs = {o["landmark"]: o for o in vision.observe(frame, pan, 0.0)}
        false = False
        for lm in field.landmarks:
            bx, by, d, b = _truth(field, lm, pose)
            if lm.id in obs:
                err = abs(math.remainder(obs[lm.id]["bearing"] - b, 2 * math.pi))
                bearing_errors.append(err)
                false |= err > math.radians(10)  # reported where it is not: a false detection
            if _fully_in_view(lm, bx, by, d, pan) and d < 4.0:
                in_view += 1
                detected += lm.id in obs
        false_frames += false
    assert in_view > 150
    assert detected / in_view > 0.95
    assert np.degrees(np.median(bearing_errors)) < 1.0
    assert false_frames / len(rendered) < 0.01


def test_raw_distance_bias_and_its_calibration(field, rendered):
    """Similar-triangle distances to beacons underestimate more with range (the blur
    makes blobs grow by about a pixel, a larger share of a far beacon); a cubic
    fitted on half the frames brings the held-out error (median) within 5 % in
    every 0.5 m band over the ranges seen. (Goals, three times taller in pixels,
    are biased only about 2 % at every range: one polynomial for both kinds
    cannot serve both; see the note on per-kind calibration.)"""
    vision = Vision(field, sim_colour_table(), CAM)
    pairs = []
    for pose, pan, frame in rendered:
        for o in vision.observe(frame, pan, 0.0):
            lm = field.landmarks[field.index[o["landmark"]]]
            if o["distance"] is not None and lm.kind == "beacon":
                pairs.append((o["distance"], _truth(field, lm, pose)[2]))
    pairs = np.array(pairs)
    raw = pairs[:, 0] / pairs[:, 1] - 1
    near, far = pairs[:, 1] < 1.5, (pairs[:, 1] > 3.0) & (pairs[:, 1] < 4.0)
    assert np.median(raw[far]) < np.median(raw[near]) - 0.03 < 0  # range-dependent underestimate
    train, test = pairs[::2], pairs[1::2]
    cal, _ = fit_polynomial(train[:, 0], train[:, 1], degree=3)
    corrected, _ = cal.correct(test[:, 0])
    rel = corrected / test[:, 1] - 1
    for lo in np.arange(0.5, 4.0, 0.5):
        band = (test[:, 1] >= lo) & (test[:, 1] < lo + 0.5)
        if band.sum() >= 10:
            assert abs(np.median(rel[band])) <= 0.05, lo


@pytest.mark.parametrize("frame, message", [
    (np.zeros((160, 208), np.uint8), "160x208x3 uint8"),
    (np.zeros((100, 208, 3), np.uint8), "got (100, 208, 3)"),
    (np.zeros((160, 208, 3), np.float32), "float32"),
    (b"\x00" * 100, "got bytes"),
])
def test_malformed_frames_are_one_line_errors(field, frame, message):
    vision = Vision(field, sim_colour_table(), CAM)
    with pytest.raises(FrameError) as e:
        vision.observe(frame)
    assert message in str(e.value) and "\n" not in str(e.value)
    assert vision.stats.bad_frames == 1


@pytest.mark.parametrize("value", [0, 128, 255])
def test_one_colour_and_noise_frames_give_nothing(field, value):
    vision = Vision(field, sim_colour_table(), CAM)
    assert vision.observe(np.full((160, 208, 3), value, np.uint8)) == []
    noise = np.random.default_rng(value).integers(0, 256, (160, 208, 3), dtype=np.uint8)
    assert len(vision.observe(noise)) <= 1  # random pixels rarely stack into a beacon


def test_blobs_of_synthetic_shapes():
    classes = np.zeros((20, 30), np.uint8)
    classes[2:6, 3:9] = 1  # a rectangle
    classes[10:15, 5:7] = 1  # an L ...
    classes[14:16, 5:12] = 1  # ... joined at the bottom
    classes[2:4, 20:22] = 2  # another class
    classes[8, 25] = 1  # a speck
    found = blobs(classes, [1, 2], min_pixels=2)
    assert [(b.cls, b.u0, b.u1, b.v0, b.v1, b.pixels) for b in found] == [
        (1, 3, 9, 2, 6, 24), (1, 5, 12, 10, 16, 22), (2, 20, 22, 2, 4, 4)]
    assert found[0].cu == pytest.approx(6.0) and found[0].cv == pytest.approx(4.0)


def test_colour_table_file(tmp_path):
    table = sim_colour_table()
    p = tmp_path / "colours.msgpack"
    table.save(p)
    again = load_colour_table(p)
    assert again.classes == table.classes
    frame = np.random.default_rng(1).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    np.testing.assert_array_equal(again.segment(frame), table.segment(frame))
    assert len(p.read_bytes()) < 4096  # compact
    (tmp_path / "bad.msgpack").write_bytes(msgpack.packb([1, 2, 3]))
    with pytest.raises(ConfigError, match=r"not a colour table \(version 1: thresholds, 2: a lookup table\)"):
        load_colour_table(tmp_path / "bad.msgpack")
    with pytest.raises(ConfigError, match="cannot read"):
        load_colour_table(tmp_path / "none.msgpack")
    with pytest.raises(ConfigError, match="at most 15 classes"):
        ColourTable([f"c{k}" for k in range(16)], *[np.zeros(256, np.uint16)] * 3)


def test_shipped_table_is_the_simulators():

    shipped = load_colour_table(SIM_COLOUR_TABLE)
    table = sim_colour_table().to_lookup(SIM_TABLE_BITS)
    assert shipped.classes == table.classes and shipped.bits == table.bits
    np.testing.assert_array_equal(shipped.lut, table.lut)


@pytest.mark.slow  # renders 3000 frames (24 s): run with -m slow
def test_localization_from_frames_within_1_5x_of_landmark_level(field, calibration):
    """Condition all on the same figure-8 trajectory, through rendered frames and
    vision versus the landmark-level simulator (each with its own calibration)."""
    from hal.sim.scenarios import simulate
    from onboard.landmarks.config import FilterConfig
    from conftest import replay_records
    from tools.metrics import pose_errors
    from tools.experiments.sim_calibration import simulated_calibration

    vision_cal = simulated_calibration(field, camera="frames", seconds=60.0)
    errors = {}
    for camera, cal in (("landmarks", calibration), ("frames", vision_cal)):
        steps = list(replay_records(simulate(field, "figure-8", 40.0, seed=7, camera=camera), FilterConfig(), cal, seed=7))
        pos, _ = pose_errors(steps)
        errors[camera] = pos[300:].mean()  # after 10 s of global localization
    assert errors["frames"] < 1.5 * errors["landmarks"]


def test_runtime_runs_vision_and_replays_frames_identically(field, tmp_path):
    from conftest import record_run, replay_estimates
    from onboard.logs.log_format import read_log

    log = tmp_path / "frames.log"
    live, stats = record_run(["--hal", "sim://?seed=5&camera=frames&scenario=figure-8"], 120, log)
    assert stats["frames"] == 120 and stats["vision_ms_median"] > 0 and stats["bad_records"] == 0
    recs = list(read_log(log))
    assert sum(r["type"] == "frame" for r in recs) == 120 and not any(r["type"] == "landmarks" for r in recs)
    assert replay_estimates(log) == live.estimates


def test_a_bad_frame_in_the_loop_is_counted(field):
    from hal.base import Backend
    from onboard.behaviour.behaviour import BehaviourConfig
    from onboard.landmarks.config import FilterConfig
    from onboard.runtime.config import RuntimeConfig
    from onboard.landmarks.localizer import Localizer
    from conftest import driver_of
    from onboard.runtime.loop import Runtime

    class Broken(Backend):
        def poll(self):
            return [{"type": "frame", "t": 0.1, "width": 208, "height": 160, "data": b"\x00" * 10},
                    {"type": "frame", "t": 0.2, "width": "wide"}]

    rt = Runtime(Broken(), driver_of(Localizer(field, FilterConfig())), RuntimeConfig(telemetry=""), BehaviourConfig())
    rt.cycle()
    assert rt.driver.bad_records == 2 and rt.driver.frames == 0


def test_calib_colors_learns_a_table_that_finds_the_landmarks(field, rendered, tmp_path, capsys):
    from tools.cli import main

    out = tmp_path / "learned.msgpack"
    assert main(["calib", "colors", "--from-sim", "20", "--seed", "3", "--out", str(out)]) == 0
    report = capsys.readouterr().out
    assert "confusion on 6 held-out frames" in report and "pink:" in report
    vision = Vision(field, load_colour_table(out), CAM)
    in_view = detected = 0
    for pose, pan, frame in rendered[:120]:
        got = {o["landmark"] for o in vision.observe(frame, pan, 0.0)}
        for lm in field.landmarks:
            bx, by, d, _ = _truth(field, lm, pose)
            if _fully_in_view(lm, bx, by, d, pan) and d < 4.0:
                in_view += 1
                detected += lm.id in got
    assert detected / in_view > 0.95


def test_calib_colors_bad_input(tmp_path, capsys):
    from tools.cli import main

    np.savez(tmp_path / "bad.npz", frame=np.zeros((4, 4), np.uint8))
    assert main(["calib", "colors", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "t.msgpack")]) == 2
    assert main(["calib", "colors", "--out", str(tmp_path / "t.msgpack")]) == 2
    frame = np.zeros((8, 8, 3), np.uint8)
    np.savez(tmp_path / "empty.npz", frame=frame, labels=np.zeros((8, 8), np.uint8), names=np.array(["hall"]))
    assert main(["calib", "colors", str(tmp_path / "empty.npz"), str(tmp_path / "empty.npz"),
                 "--out", str(tmp_path / "t.msgpack")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("legged-mcl calib: error: ") for line in err)


def test_cut_and_partly_hidden_landmarks_are_handled_as_documented(field):
    """A goal cut at the image's side is not reported (its centre is out of view) and counted;
    a beacon whose top is cut by the image border is reported by bearing alone, at half
    confidence; a goal in full view is reported with its distance."""
    renderer, vision = Renderer(field, CAM), Vision(field, sim_colour_table(), CAM)
    goal = field.landmarks[field.index["goal-yellow"]]
    pose = (goal.x - 1.2, 0.0, 0.0)
    rng = np.random.default_rng(5)
    seen = {}
    for pan in np.linspace(0.0, 0.75, 16):
        obs = {o["landmark"]: o for o in vision.observe(renderer.frame(pose, pan, 0.0, rng), pan, 0.0)}
        seen[round(float(pan), 3)] = obs.get("goal-yellow")
    assert seen[0.0] is not None and seen[0.0]["distance"] == pytest.approx(1.2, rel=0.15)
    assert vision.rejected["goal_cut_at_side"] > 0  # panned away: cut at the side, then not reported
    assert any(v is None for v in seen.values())
    beacon = field.landmarks[field.index["beacon-pink-yellow"]]
    near = (beacon.x - 0.5, beacon.y, 0.0)  # 50 cm away, head tilted down: the beacon's top above the image
    for tilt in (0.2, -0.2):  # and tilted up: its bottom under the image
        cut = [o for o in vision.observe(renderer.frame(near, 0.0, tilt, rng), 0.0, tilt) if o["landmark"] == beacon.id]
        assert cut and cut[0]["distance"] is None and cut[0]["confidence"] <= 0.5
    whole = [o for o in vision.observe(renderer.frame(near, 0.0, 0.0, rng), 0.0, 0.0) if o["landmark"] == beacon.id]
    assert whole and whole[0]["distance"] == pytest.approx(0.5, rel=0.1)


def test_the_look_alike_checks_count_their_rejections_in_the_runtime_stats(field):
    from onboard.runtime.driver import Driver
    from onboard.vision.detector import CameraReader, frame_record
    from onboard.landmarks.config import FilterConfig
    from onboard.landmarks.localizer import Localizer

    vision = Vision(field, sim_colour_table(), CAM)
    driver = Driver(Localizer(field, FilterConfig()), field=field, camera=CameraReader(field, vision))
    frame = np.zeros((160, 208, 3), np.uint8)
    frame[...] = (90, 128, 128)  # grey walls, no field green anywhere
    frame[50:80, 60:150] = (190, 50, 160)  # a yellow box: a goal's colour, standing on nothing green
    assert driver.feed(frame_record(0.1, frame, 0.0, 0.0)).observations == []
    counters = driver.counters()
    assert counters["vision_rejected_goal_not_on_green"] == 1
    assert set(counters) >= {f"vision_rejected_{k}" for k in vision.rejected}


def test_calib_colors_learns_from_png_frames_and_their_label_images(field, tmp_path, capsys):
    from PIL import Image

    from hal.sim.render import LABELS
    from tools.cli import main

    renderer, rng = Renderer(field, CAM), np.random.default_rng(8)
    paths = []
    for k in range(8):
        pose = (rng.uniform(-2.0, 2.0), rng.uniform(-1.3, 1.3), rng.uniform(-math.pi, math.pi))
        frame, labels = renderer.frame_and_labels(pose, float(rng.uniform(-1.3, 1.3)), 0.0, rng)
        Image.fromarray(frame).save(tmp_path / f"f{k}.png")  # Y, Cb, Cr in the R, G, B channels, as Tekkotsu's
        Image.fromarray(labels.astype(np.uint8)).save(tmp_path / f"f{k}.labels.png")
        paths.append(str(tmp_path / f"f{k}.png"))
    out = tmp_path / "table.msgpack"
    assert main(["calib", "colors", *paths, "--names", ",".join(LABELS), "--out", str(out)]) == 0
    assert "right" in capsys.readouterr().out  # the confusion on held-out frames
    table = load_colour_table(out)
    assert {"pink", "yellow", "blue", "green"} <= set(table.classes)
    assert main(["calib", "colors", paths[0], "--out", str(out), "--force"]) == 2
    assert "need --names" in capsys.readouterr().err
