"""Measuring the odometry calibration on the robot, without ground truth:
`legged-mcl calib odometry collect --robot URL --out ODOM.toml`.

Two runs, each measured by hand with a tape:
1. Straight: the robot walks forward until its walk engine reports `distance` m,
   then stands until it has stopped (a walk that lags its commands moves on a
   little after them: after it settles, the whole displacement is the scale times
   the whole command). The user types how far it really went along its starting
   heading and how far it ended to the side (left positive): forward_scale is the
   first over the reported distance, and a constant turn of k rad/m bends a
   straight walk of d m sideways by k d^2 / 2, which gives turn_per_metre.
2. Turning: `turns` full turns in place, counter-clockwise; the user types how
   many degrees the robot ended past its starting heading (negative: short of it):
   turn_scale is the true turn over the reported one.
sideways_scale is not measured here (1; fit it from logs with truth).
"""

import math
import time

import numpy as np

from calib.fit import CalibrationError
from onboard.logs import records as R
from onboard.runtime.odometry_calibration import OdometryCalibration

SPEED = 0.15  # m/s: a slow walk slips least differently from a fast one... and is safe
TURN_RATE = 0.8  # rad/s
SETTLE_SECONDS = 1.5  # standing after a run: the walk finishes its step, the body stops


def _drive(backend, command, done, rate, pace, max_seconds):
    """Walk `command` until `done(reported)` (reported: summed dx, dy, dtheta), then stand
    SETTLE_SECONDS; returns the reported sums."""
    reported = np.zeros(3)
    end = time.monotonic() + max_seconds
    polls = 0
    while not done(reported):
        if time.monotonic() > end or polls > max_seconds * rate:
            backend.walk(0.0, 0.0, 0.0)
            raise CalibrationError(f"the walk engine reported only {reported[0]:.2f} m, {math.degrees(reported[2]):.0f} "
                                   f"deg in {max_seconds:.0f} s: is the robot walking (and its odometry arriving)?")
        backend.walk(*command)
        reported += _odometry(backend.poll())
        polls += 1
        pace()
    for _ in range(int(SETTLE_SECONDS * rate)):
        backend.walk(0.0, 0.0, 0.0)
        reported += _odometry(backend.poll())
        pace()
    return reported


def _odometry(records):
    out = np.zeros(3)
    for rec in records:
        if isinstance(rec, dict) and rec.get("type") == R.ODOMETRY:
            out += (rec["dx"], rec["dy"], rec["dtheta"])
    return out


class Quit(CalibrationError):
    """The user quit (q, or the end of input) before the runs were measured: nothing is written."""


QUIT = ("q", "quit")


def _answer(ask, prompt):
    """One line from the user; Quit on q or on the end of input (Ctrl-D)."""
    try:
        line = ask(prompt).strip()
    except EOFError:
        raise Quit("input ended before the runs were measured: nothing written") from None
    if line.lower() in QUIT:
        raise Quit("quit before the runs were measured: nothing written")
    return line


def _number(ask, prompt, lo, hi):
    while True:
        line = _answer(ask, prompt)
        try:
            value = float(line)
            if lo <= value <= hi:
                return value
        except ValueError:
            pass
        print(f"not a number in {lo:g}..{hi:g}: {line!r} (q quits)")


def collect_odometry(backend, distance=1.0, turns=2, rate=30.0, ask=input, say=print):
    """The two runs on `backend` (a HAL backend: it walks); (OdometryCalibration, statistics)."""
    if not 0.3 <= distance <= 10 or not 1 <= turns <= 10:
        raise CalibrationError("--distance must be in 0.3..10 m and --turns in 1..10")
    simulated = backend.header.get("source") == "sim"  # it steps once per poll: no need to wait
    pace = (lambda: None) if simulated else (lambda: time.sleep(1.0 / rate))
    say(f"1/2 straight: put the robot on a mark, a tape along its heading, with {distance:g} m free ahead.")
    _answer(ask, "press Enter to walk (q quits)> ")
    straight = _drive(backend, (SPEED, 0.0, 0.0), lambda r: r[0] >= distance, rate, pace,
                      max_seconds=4 * distance / SPEED + 10)
    say(f"the walk engine reports {straight[0]:.3f} m forward, {straight[1]:+.3f} m sideways, "
        f"{math.degrees(straight[2]):+.1f} deg")
    along = _number(ask, "measured distance along the tape (m)> ", 0.1, 20.0)
    side = _number(ask, "measured offset to the side of the tape (m, left positive)> ", -5.0, 5.0)
    say(f"2/2 turning: {turns} full turns in place, counter-clockwise; note the robot's heading.")
    _answer(ask, "press Enter to turn (q quits)> ")
    turned = _drive(backend, (0.0, 0.0, TURN_RATE), lambda r: r[2] >= 2 * math.pi * turns, rate, pace,
                    max_seconds=4 * 2 * math.pi * turns / TURN_RATE + 10)
    say(f"the walk engine reports {math.degrees(turned[2]):.1f} deg")
    past = _number(ask, "degrees past the starting heading it ended (negative: short of it)> ", -170.0, 170.0)
    true_turn = 2 * math.pi * turns + math.radians(past)
    reported_forward = math.hypot(straight[0], straight[1])
    cal = OdometryCalibration(forward_scale=float(along / reported_forward), sideways_scale=1.0,
                              turn_scale=float(true_turn / turned[2]),
                              turn_per_metre=float(2 * side / along**2 - straight[2] / reported_forward))
    try:
        cal.validate()
    except ValueError as e:
        raise CalibrationError(f"the measurements give {e}: measure again") from None
    statistics = {"distance_reported": round(reported_forward, 4), "distance_measured": along, "side_measured": side,
                  "turn_reported_deg": round(math.degrees(turned[2]), 2),
                  "turn_measured_deg": round(math.degrees(true_turn), 2)}
    say("note: sideways_scale is not measured by collect (1); fit it from logs with truth")
    return cal, statistics
