"""The calibration how-to's collect procedures (docs/calibration.md, "Rehearse them
with the fake controller"), run as written: `legged-mcl fake-controller` in one
process, moved by typing at its console as a person moves a robot, and `calib
collect` / `calib odometry collect` in another, over the serial link. The answers
typed are what a tape would say: the fake controller's `where` after a `mark`."""

import queue
import re
import subprocess
import sys
import threading
import time

import pytest

from calib.samples import read_samples
from onboard.runtime.odometry_calibration import load_odometry_calibration

TIMEOUT = 120.0  # s for any one expected line (a loaded machine is slow; the line is counted, not timed)


class Console:
    """A command's process with its standard input and output: `send` a line, `expect` text."""

    def __init__(self, *args):
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.cli", *args], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.out, self.seen = queue.Queue(), ""
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        while True:
            c = self.proc.stdout.read(1)
            if not c:
                self.out.put(None)
                return
            self.out.put(c)

    def expect(self, pattern):
        """Wait for `pattern` (a regex) in what the process printed since the last match; the match."""
        deadline = time.monotonic() + TIMEOUT
        while True:
            m = re.search(pattern, self.seen)
            if m:
                self.seen = self.seen[m.end():]
                return m
            try:
                c = self.out.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                c = None
            if c is None:
                raise AssertionError(f"no {pattern!r} in what it printed: {self.seen[-800:]!r}")
            self.seen += c

    def send(self, line):
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self, stop=False):
        """Its exit status: once it ends by itself (`stop`: after a SIGTERM, as a service is stopped)."""
        if stop:
            self.proc.terminate()
        try:
            return self.proc.wait(timeout=TIMEOUT)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()


@pytest.fixture
def fake(tmp_path):
    link = tmp_path / "robot"
    robot = Console("fake-controller", "--link", str(link), "--pose=-1,0,0", "--seed", "2")
    robot.expect("move the robot by typing here")
    yield robot, f"serial://{link}"
    assert robot.close(stop=True) == 0


def where(robot):
    robot.send("where")
    m = robot.expect(r"since the mark: ([-+.\d]+) m ahead, ([-+.\d]+) m left, turned ([-+.\d]+) deg")
    return tuple(float(v) for v in m.groups())


def test_distance_samples_are_collected_as_the_how_to_says(fake, tmp_path):
    robot, url = fake
    out = tmp_path / "venue.csv"
    collect = Console("calib", "collect", "--robot", url, "--landmark", "goal-yellow", "--out", str(out))
    collect.expect(r"actual distance \(m\)> ")
    robot.send("pose 0 0 3.1416")  # facing away: nothing taken
    robot.expect("heading")
    collect.send("2.2")
    collect.expect("not in view")
    for d in (1.5, 2.5, 3.5):  # "1. Put the robot facing the landmark. 2. Measure. 3. Type the distance."
        robot.send(f"face goal-yellow {d} 10")
        robot.expect("heading")
        collect.expect(r"actual distance \(m\)> ")
        collect.send(f"{d}")
        collect.expect("measured")
    collect.expect(r"bands covered; still to take")
    collect.send("q")
    collect.expect("3 samples appended")
    assert collect.close() == 0
    rows = read_samples(out)
    assert [r.actual for r in rows] == [1.5, 2.5, 3.5] and {r.kind for r in rows} == {"goal"}
    assert all(0.7 < r.measured / r.actual < 1.0 for r in rows)  # the simulator reads short, more so far away


def test_the_odometry_is_collected_as_the_how_to_says(fake, tmp_path):
    robot, url = fake
    out = tmp_path / "venue-cal.toml"
    collect = Console("calib", "odometry", "collect", "--robot", url, "--out", str(out), "--distance", "0.6",
                      "--turns", "1")
    robot.send("mark")  # the robot on a mark, a tape along its heading
    robot.expect("since the mark")
    collect.expect(r"press Enter to walk")
    collect.send("")
    collect.expect(r"measured distance along the tape \(m\)> ")
    ahead, left, _ = where(robot)
    assert 0.4 < ahead < 0.9
    collect.send(f"{ahead:.3f}")
    collect.expect(r"side of the tape \(m, left positive\)> ")
    collect.send(f"{left:.3f}")
    collect.expect(r"press Enter to turn")
    robot.send("mark")  # note the robot's heading
    robot.expect("since the mark")
    collect.send("")
    collect.expect(r"ended \(negative: short of it\)> ")
    _, _, turned = where(robot)
    collect.send(f"{turned:.1f}")
    collect.expect(r"forward_scale")
    assert collect.close() == 0
    cal = load_odometry_calibration(out)
    assert 0.8 < cal.forward_scale < 1.2 and 0.8 < cal.turn_scale < 1.2


def test_quitting_the_odometry_collect_writes_nothing_and_never_walks(fake, tmp_path):
    robot, url = fake
    out = tmp_path / "venue-cal.toml"
    robot.send("mark")
    robot.expect("since the mark")
    collect = Console("calib", "odometry", "collect", "--robot", url, "--out", str(out))
    collect.expect(r"press Enter to walk")
    collect.send("q")  # q at the first prompt: it must not walk
    collect.expect("quit before the runs were measured: nothing written")
    assert collect.close() == 1
    ahead, left, turned = where(robot)
    assert abs(ahead) < 0.02 and abs(left) < 0.02 and not out.exists()
    collect = Console("calib", "odometry", "collect", "--robot", url, "--out", str(out))
    collect.expect(r"press Enter to walk")
    collect.proc.stdin.close()  # Ctrl-D: the end of input, no traceback
    collect.expect("input ended before the runs were measured: nothing written")
    assert collect.close() == 1 and "Traceback" not in collect.seen and not out.exists()


def test_the_help_says_what_each_spelling_takes(capsys):
    from tools.cli import main

    with pytest.raises(SystemExit):
        main(["calib", "odometry", "collect", "--help"])
    text = capsys.readouterr().out
    assert "usage: legged-mcl calib odometry collect" in text and "--robot URL" in text and "LOG" not in text
    assert "(default: 1.0)" in text  # defaults are shown
    with pytest.raises(SystemExit):
        main(["calib", "odometry", "--help"])
    assert "LOG" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["calib", "--help"])
    text = capsys.readouterr().out
    assert "SUPPRESS" not in text and "odometry-collect" not in text
    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    assert "identity when absent" not in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["deploy", "--help"])
    assert "/opt/legged-mcl" in capsys.readouterr().out  # never reflowed into "/opt/legged- mcl"
