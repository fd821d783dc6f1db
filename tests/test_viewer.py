"""Issue 8: the viewer (its API, and the page in headless Chromium), MCAP export
read back with the mcap reader, and the plot command."""

import json
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import msgpack
import pytest

from conftest import record_run
from onboard.resources import shipped_path
from onboard.runtime.launcher import build, parse_launch
from onboard.logs.log_format import read_log
from tools.viewer.timeline import log_timeline
from tools.viewer.view_cmd import open_source, serve

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
CORRIDOR = shipped_path("maps", "corridor.yaml")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 20 s figure-8 with kidnaps, recorded by the runtime (so it has stats records):
    (log, the runtime's per-frame estimates)."""
    log = tmp_path_factory.mktemp("view") / "run.log"
    runtime, _ = record_run(["--hal", "sim://?seed=3&scenario=figure-8&disturbance=kidnap&every=8"], 600, log)
    return log, runtime.estimates


@pytest.fixture(scope="module")
def run_log(recorded):
    return recorded[0]


@pytest.fixture(scope="module")
def corridor_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("view") / "corridor.log"
    record_run(["--hal", f"sim://?map={CORRIDOR}&seed=1", "--task", "patrol"], 150, log)
    return log


def _get(url):
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


def test_the_api_serves_what_the_filter_computed(run_log):
    source = open_source(str(run_log))
    server, url = serve(source, port=0)
    try:
        meta = _get(url + "api/meta")
        timeline = log_timeline(run_log)
        assert meta["source"] == "log" and meta["frames"] == len(timeline.frames) == 600
        assert meta["world"]["kind"] == "field" and len(meta["world"]["landmarks"]) == 6
        frame = _get(url + "api/frame?i=123")
        assert frame["x"] == pytest.approx(timeline.frames[123]["x"]) and len(frame["particles"]["x"]) == 200
        assert frame["truth"] is not None
        assert sum(bool(f["observations"]) for f in timeline.frames) > 150  # rays to draw in many frames
        series = _get(url + "api/series")
        assert len(series["t"]) == 600 and "filter_ms_median" in series["stats"] and len(series["stats"]["t"]) >= 15
        with pytest.raises(urllib.error.HTTPError):
            _get(url + "api/live")  # a log has no live endpoint
    finally:
        server.shutdown()


def test_a_recorded_run_replays_to_the_robots_estimates(recorded):
    """The timeline replays with the log's recorded config, calibration and seed: it
    shows the estimates the runtime had, frame for frame."""
    log, estimates = recorded
    timeline = log_timeline(log)
    assert [(f["t"], f["x"], f["y"], f["theta"]) for f in timeline.frames] == estimates
    assert all(f["error"] is not None for f in timeline.frames)


def test_a_laser_log_shows_its_map(corridor_log):
    source = open_source(str(corridor_log))
    meta = source.meta()
    assert meta["world"]["kind"] == "map" and len(meta["world"]["markers"]) == 3
    assert meta["world"]["width"] == 260 and meta["frames"] == 150


def test_bad_sources_are_one_line_errors(tmp_path):
    from onboard.errors import LeggedMclError

    with pytest.raises(LeggedMclError, match="no such log"):
        open_source(str(tmp_path / "none.log"))
    (tmp_path / "bad.log").write_bytes(b"\x93not a log")
    with pytest.raises(LeggedMclError):
        open_source(str(tmp_path / "bad.log"))


# -- in a real browser ------------------------------------------------------------------

def _browser():
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip(f"no browser: {CHROMIUM} and {CHROMEDRIVER} are needed "
                    "(Debian: apt-get install chromium chromium-driver; .ci/run installs them)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[dev]')")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    # as root in a closed network: no sandbox, and no background connections to refuse
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--window-size=1300,800"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def _wait(driver, condition, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        state = driver.execute_script("return window.viewerState")
        if state and condition(state):
            return state
        time.sleep(0.05)
    raise AssertionError(f"timed out; last viewer state: { {k: state.get(k) for k in ('frame', 'drawn', 'ready')} }")


def _pixel(driver, u, v):
    return driver.execute_script(
        "return Array.from(document.getElementById('world').getContext('2d')"
        ".getImageData(arguments[0], arguments[1], 1, 1).data)", int(round(u)), int(round(v)))


def test_the_page_draws_the_log_seeks_and_plays(run_log, tmp_path):
    driver = _browser()
    source = open_source(str(run_log))
    server, url = serve(source, port=0)
    timeline = source.timeline
    try:
        driver.get(url + "?paused")  # ?paused: it would play on open
        state = _wait(driver, lambda s: s.get("ready"))
        first = timeline.frames[0]
        assert state["frame"] == 0 and not state["playing"]
        assert state["estimate"]["x"] == pytest.approx(first["x"]) and state["estimate"]["y"] == pytest.approx(first["y"])
        assert state["particles"]["x"] == pytest.approx(first["particles"]["x"])
        r, g, b, _ = _pixel(driver, *state["estimate"]["px"])  # the estimate's marker is drawn where it says
        assert r > 150 and g < 120 and b < 120
        u, v = state["particles"]["px"][0]
        assert 0 <= u <= 760 and 0 <= v <= 520
        # seek with the slider
        driver.execute_script("const s = document.getElementById('slider'); s.value = 400;"
                              "s.dispatchEvent(new Event('input'));")
        state = _wait(driver, lambda s: s.get("frame") == 400)
        assert state["estimate"]["x"] == pytest.approx(timeline.frames[400]["x"])
        assert state["truth"] == pytest.approx(timeline.frames[400]["truth"])
        # play at 8x: frames advance with time
        driver.execute_script("document.getElementById('speed').value = '8';"
                              "document.getElementById('speed').dispatchEvent(new Event('change'));")
        driver.find_element("id", "play").click()
        state = _wait(driver, lambda s: s.get("frame", 0) > 430)
        shot = tmp_path / "viewer.png"
        driver.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000
    finally:
        driver.quit()
        server.shutdown()


def test_the_page_keeps_up_with_a_live_robot():
    """A runtime at its real 30 Hz publishing telemetry; the page follows it and its
    latest drawn pose is never more than a few frames behind the robot's."""
    import socket

    driver = _browser()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    runtime, _ = build(parse_launch(["--hal", "sim://?seed=4&scenario=figure-8", "--telemetry",
                                     f"tcp://127.0.0.1:{port}"]))
    loop = threading.Thread(target=runtime.run, kwargs={"cycles": 1800}, daemon=True)  # 60 s at most: stopped below
    loop.start()
    source = open_source(f"tcp://127.0.0.1:{port}")
    server, url = serve(source, port=0)
    try:
        driver.get(url)
        _wait(driver, lambda s: s.get("ready") and s.get("mode") == "live", timeout=15)
        time.sleep(2.0)
        state = driver.execute_script("return window.viewerState")
        behind = runtime.sensor_t - state["t"]
        assert behind < 0.5, behind  # not falling behind (drops frames instead)
        assert state["drawn"] >= 30  # about 2 s of 30 Hz poses at least partly drawn
    finally:
        runtime.stop()
        loop.join(5)
        driver.quit()
        server.shutdown()
        source.close()
        runtime.telemetry.close()


# -- MCAP and plots -----------------------------------------------------------------------

@pytest.mark.parametrize("encoding", ["json", "msgpack"])
def test_export_to_mcap_reads_back(run_log, tmp_path, encoding):
    from mcap.reader import make_reader

    from tools.commands.export_cmd import export

    out = tmp_path / f"run-{encoding}.mcap"
    counts, reader, _ = export(run_log, out, encoding)
    assert reader.warning is None
    records = list(read_log(run_log))[1:]
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        own = [c for c in summary.channels.values() if not c.topic.startswith(("/foxglove/", "/tf"))]
        assert {c.message_encoding for c in own} == {encoding}  # Foxglove's channels are json in both
        got = {}
        for schema, channel, message in reader.iter_messages():
            body = json.loads(message.data) if channel.message_encoding == "json" else \
                msgpack.unpackb(message.data, raw=False)
            got.setdefault(channel.topic, []).append((message.log_time, body))
        meta = list(reader.iter_metadata())
    assert meta[0].name == "legged-mcl header" and "robot" in meta[0].metadata
    for kind in ("odometry", "landmarks", "truth", "stats"):
        mine = [r for r in records if r["type"] == kind]
        assert len(got[f"/{kind}"]) == len(mine) > 0
        t, body = got[f"/{kind}"][5]
        epoch = next(read_log(run_log))["wall_clock"]["unix"]  # stamped with the run's wall clock
        assert abs(t - round((epoch + mine[5]["t"]) * 1e9)) < 1000  # ns: the float sum's rounding
        if kind == "odometry":
            assert body["dx"] == pytest.approx(mine[5]["dx"])
    assert len(got["/estimate"]) == 600
    assert counts["/estimate"] == 600


def test_plot_writes_four_pngs(corridor_log, tmp_path, capsys):
    from tools.cli import main

    assert main(["plot", str(corridor_log), "--out", str(tmp_path / "plots")]) == 0
    for png in ("trajectory.png", "error.png", "particles.png", "cycle-time.png"):
        assert (tmp_path / "plots" / png).stat().st_size > 5_000
    assert "wrote" in capsys.readouterr().out


def test_export_of_a_bad_log_writes_nothing(tmp_path, capsys):
    from tools.cli import main

    (tmp_path / "bad.log").write_bytes(b"\x05")
    assert main(["export", str(tmp_path / "bad.log"), "--mcap", str(tmp_path / "out.mcap")]) == 2
    assert "not a map" in capsys.readouterr().err and not (tmp_path / "out.mcap").exists()


def _drawn(png, box, colour, tol=40):
    """Pixels of `png` inside `box` (left, top, right, bottom) within `tol` of `colour` (RGB)."""
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), int)[box[1]:box[3], box[0]:box[2]]
    return int((np.abs(img - np.array(colour)).max(axis=2) <= tol).sum())


WORLD_BOX = (10, 70, 770, 590)  # the world canvas in a 1300x800 window (header and controls above it)


def test_the_page_plays_on_open_with_labels_keys_and_a_drawn_first_screenshot(run_log, field, tmp_path):
    source = open_source(str(run_log))
    server, url = serve(source, port=0)
    try:
        # a screenshot tool: Chromium's own --screenshot, taken as the page loads (no waiting for fetches)
        shot = tmp_path / "first.png"
        res = subprocess.run([CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                              "--no-first-run", "--disable-background-networking", "--disable-component-update",
                              "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1300,800",
                              f"--screenshot={shot}", url], capture_output=True, timeout=60) \
            if Path(CHROMIUM).exists() else pytest.skip(f"no browser: {CHROMIUM}")
        assert res.returncode == 0 and shot.exists(), res.stderr[-500:]
        assert _drawn(shot, WORLD_BOX, (0xdf, 0xee, 0xdd), tol=6) > 50_000  # the carpet
        assert _drawn(shot, WORLD_BOX, (0xd8, 0x41, 0x2f)) > 20  # the estimate
        assert _drawn(shot, WORLD_BOX, (0x3a, 0x6f, 0xd8)) > 100  # particles
        driver = _browser()
        try:
            driver.get(url)
            state = _wait(driver, lambda s: s.get("playing") and s.get("frame", 0) > 5)  # plays on open
            assert sorted(state["labels"]) == sorted(str(lm.id) for lm in field.landmarks)
            keys = state["keys"]
            assert set(keys) == {"chart-error", "chart-confidence", "chart-timing", "chart-overruns"}
            assert all(keys.values()) and {"filter", "total"} <= set(keys["chart-timing"])
            shot = tmp_path / "playing.png"
            driver.save_screenshot(str(shot))
            assert _drawn(shot, WORLD_BOX, (0xe3, 0xa2, 0x1a)) > 10  # observation rays
        finally:
            driver.quit()
    finally:
        server.shutdown()


def test_a_laser_log_shows_its_scans_and_labelled_markers(corridor_log, tmp_path):
    driver = _browser()
    source = open_source(str(corridor_log))
    server, url = serve(source, port=0)
    try:
        driver.get(url + "?paused")
        state = _wait(driver, lambda s: s.get("ready"))
        assert state["scanPoints"] > 20 and state["labels"] == ["marker 0", "marker 1", "marker 2"]
        shot = tmp_path / "laser.png"
        driver.save_screenshot(str(shot))
        assert _drawn(shot, WORLD_BOX, (0x55, 0x55, 0x55), tol=10) > 100  # scan endpoints
    finally:
        driver.quit()
        server.shutdown()


def test_a_live_laser_robot_shows_scans_then_goes_stale():
    import socket

    driver = _browser()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    runtime, _ = build(parse_launch(["--hal", "sim://?map=corridor&seed=1", "--telemetry", f"tcp://127.0.0.1:{port}"]))
    loop = threading.Thread(target=runtime.run, kwargs={"cycles": 600}, daemon=True)
    loop.start()
    source = open_source(f"tcp://127.0.0.1:{port}", map_path=None)
    server, url = serve(source, port=0)
    try:
        driver.get(url)
        state = _wait(driver, lambda s: s.get("ready") and s.get("scanPoints", 0) > 20, timeout=20)
        assert state["stale"] is False and state["labels"] == ["marker 0", "marker 1", "marker 2"]
        runtime.stop()
        loop.join(5)
        state = _wait(driver, lambda s: s.get("stale"), timeout=10)
        assert state["poseAge"] > 2.0
        assert driver.find_element("id", "status").text.startswith("STALE: no pose for")
    finally:
        runtime.stop()
        loop.join(5)
        driver.quit()
        server.shutdown()
