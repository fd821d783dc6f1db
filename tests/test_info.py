"""`legged-mcl info LOG`: what a log holds, as rosbag info says it."""

import json

from conftest import record_run
from onboard.logs.log_format import LogWriter, read_log
from tools.cli import main


def test_info_says_what_a_runtime_recording_holds(tmp_path, capsys):
    log = tmp_path / "run.log"
    record_run(["--hal", "sim://?seed=3"], 300, log)
    assert main(["info", str(log)]) == 0
    text = capsys.readouterr().out
    for expected in ("duration:    10.0 s", "robot:       legged (landmarks), field paper", "estimate       300    30.00 Hz",
                     "particles       10     1.00 Hz", "no recording gaps", "bad records: 0",
                     "verifies:    yes: all 300 estimates bit for bit", "started:     20"):
        assert expected in text, (expected, text)
    assert main(["info", str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["records"]["odometry"]["count"] == 300 and info["verifies"]["verified"] is True
    assert info["machine"]["arch"] and info["start_utc"].endswith("Z")


def test_info_on_damage_gaps_and_what_is_not_a_log(tmp_path, capsys):
    log = tmp_path / "run.log"
    record_run(["--hal", "sim://?seed=3"], 120, log)
    records = list(read_log(log))
    cut = [r for r in records if r["type"] != "recording"]
    cut = cut[:200] + [dict(cut[200], t="soon")] + [r for r in cut[201:] if r["t"] < 2.0 or r["t"] > 3.5]
    cut.insert(250, {"type": "gap", "t": cut[249]["t"], "dropped": 7, "reason": "disk full"})
    bad = tmp_path / "bad.log"
    with LogWriter(bad) as w:
        for r in cut:
            w.write(r)
    with open(bad, "ab") as f:
        f.write(b"\x92\x01")  # a record cut short
    assert main(["info", str(bad), "--no-verify"]) == 0
    text = capsys.readouterr().out
    assert "bad records: 1 (skipped)" in text and "reading ended early" in text
    assert "recording resumed at" in text and "7 records dropped" in text
    assert "without a camera frame or scan over 1 s (longest 1.6 s" in text
    assert "trailer:     none" in text and "verifies" not in text
    (tmp_path / "x.txt").write_text("hello")
    assert main(["info", str(tmp_path / "x.txt")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
