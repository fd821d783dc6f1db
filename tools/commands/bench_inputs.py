"""The benchmarks' fixed inputs and the counted runs over them (shared by
`legged-mcl bench` and `bench --budget`, tools.commands.bench and
tools.commands.bench_budget).

Filter: 15 s of the simulated figure-8 (seed 12345), cycled over; a counted
run reads it from a file (`write_bench_input`) so that N and 2N cycles, N its
length, see the same records and start-up cancels. Loop: `python -m onboard`
on the simulator, then on a replay of its recording played twice over.
Vision: 60 frames rendered at seeded random poses.
"""

import json
import os
import subprocess
import sys
import tempfile

import numpy as np

from hal.sim.scenarios import simulate
from onboard.angles import wrap_angle
from onboard.errors import LeggedMclError
from onboard.landmarks.field import load_field
from tools.experiments.sim_calibration import simulated_calibration
from tools.instruction_counts import differenced

INPUT_SECONDS = 15.0  # the fixed input: 15 s of the figure-8, cycled over (each wrap back to its start: a kidnap)
INPUT_SEED = 12345


def bench_input(seconds=INPUT_SECONDS, landmarks_seen=None):
    """Fixed seeded input: a list of (odometry record, landmarks record) pairs. With
    `landmarks_seen` k, every frame sees exactly k landmarks instead of what the
    simulated camera saw: the k nearest to the true pose (past the field's six,
    the nearest again), bearing and distance with 3 deg and 5 % noise."""
    field = load_field()
    rng = np.random.default_rng(INPUT_SEED)
    cycles, odo, truth = [], None, None
    for rec in simulate(field, "figure-8", seconds, seed=INPUT_SEED):
        if rec["type"] == "odometry":
            odo = rec
        elif rec["type"] == "truth":
            truth = rec
        elif rec["type"] == "landmarks" and odo is not None:
            if landmarks_seen is not None and truth is not None:
                rec = dict(rec, observations=_observations(field, truth, landmarks_seen, rng))
            cycles.append((odo, rec))
    return field, cycles


def _observations(field, truth, k, rng):
    """k landmark observations from the true pose (see `bench_input`)."""
    dx, dy = field.xy[:, 0] - truth["x"], field.xy[:, 1] - truth["y"]
    d = np.hypot(dx, dy)
    order = np.argsort(d)
    picks = [int(order[i % len(order)]) for i in range(k)]
    b = np.arctan2(dy, dx) - truth["theta"]
    return [{"landmark": field.landmarks[i].id, "bearing": float(wrap_angle(b[i] + rng.normal(0, 0.05))),
             "distance": float(d[i] * (1.0 + rng.normal(0, 0.05))), "confidence": 1.0} for i in picks]


def write_bench_input(path, seconds=INPUT_SECONDS, landmarks_seen=None, calibration=None):
    """The fixed input and its distance calibration (`calibration`, or fitted on a separate
    simulated run), as msgpack: what `--cycles N --input` runs. Returns its number of cycles."""
    import msgpack

    field, cycles = bench_input(seconds, landmarks_seen)
    cal = calibration if calibration is not None else simulated_calibration(field)
    with open(path, "wb") as f:
        f.write(msgpack.packb({"calibration": cal.to_toml(), "cycles": cycles}))
    return len(cycles)


def read_bench_input(path):
    """(field, cycles, calibration) from a `write_bench_input` file; LeggedMclError if unreadable."""
    import tomllib

    import msgpack

    from onboard.landmarks.distance_correction import calibration_from_dict

    try:
        with open(path, "rb") as f:
            data = msgpack.unpackb(f.read())
        cycles = [tuple(c) for c in data["cycles"]]
        cal = calibration_from_dict(tomllib.loads(data["calibration"]), path)
    except (OSError, ValueError, KeyError, TypeError, msgpack.UnpackException, tomllib.TOMLDecodeError) as e:
        raise LeggedMclError(f"{path}: not a bench input ({e})") from None
    if not cycles:
        raise LeggedMclError(f"{path}: not a bench input (no cycles)")
    return load_field(), cycles, cal


def run_cycles(loc, cycles, n, timer=None):
    """Run n filter cycles over the input (wrapping around); per-cycle seconds if timed."""
    times = np.empty(n) if timer else None
    for k in range(n):
        odo, lm = cycles[k % len(cycles)]
        t0 = timer() if timer else 0.0
        loc.odometry(odo["t"], odo["dx"], odo["dy"], odo["dtheta"])
        loc.landmarks(lm["t"], lm["observations"])
        if timer:
            times[k] = timer() - t0
    return times


FILTER_BUDGET = 1.2e6  # instructions per filter cycle at 400 particles (the performance issue's target)


def count_instructions(cfg, seed=0, condition=None, config=None, seconds=INPUT_SECONDS, quiet=False,
                       landmarks_seen=None, calibration=None):
    """(instructions per filter cycle, input cycles): callgrind totals of `bench --cycles 2n` minus
    `--cycles n` over the fixed input written once to a file, n its length (so both runs see it whole)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "input.msgpack")
        n = write_bench_input(path, seconds, landmarks_seen, calibration)

        def cmd(cycles):
            c = [sys.executable, "-m", "tools.cli", "bench", "--cycles", str(cycles), "--input", path,
                 "--particles", str(cfg.particles), "--seed", str(seed)]
            c += ["--condition", condition] if condition else []
            c += ["--config", config] if config else []
            return c

        return differenced(cmd, n, quiet=quiet), n


LOOP_SIM_URL = f"sim://?seed={INPUT_SEED}&disturbance=kidnap&every=15"
LOOP_BUDGET = 3.8e6  # instructions per whole cycle, a camera frame through vision included (20 % of 576 MHz / 30 Hz)
MEMORY_BUDGET_MB = 40.0  # the loop's peak resident memory (the ERS-7 has 64 MB, shared with the walk)


def _onboard(hal, cycles, tmp, name, extra=()):
    """Run `python -m onboard` fast on `hal`; returns its final stats."""
    stats = os.path.join(tmp, f"{name}.json")
    cmd = [sys.executable, "-m", "onboard", "--hal", hal, "--fast", "--quiet", "--telemetry", "tcp://127.0.0.1:*",
           "--record", os.path.join(tmp, f"{name}.log"), "--stats-json", stats, *extra]
    if cycles is not None:
        cmd += ["--cycles", str(cycles)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise LeggedMclError(f"python -m onboard failed: {res.stderr.strip().splitlines()[-1:]}")
    with open(stats) as f:
        return json.load(f)


def loop_runs(particles, cycles, tmp, frames=False):
    """The whole on-board loop on the simulator (rendered frames through vision with
    `frames`) and on a replay of its recording: (sim stats, replay stats, log, robot TOML)."""
    field = load_field()
    cal = os.path.join(tmp, "cal.toml")
    with open(cal, "w") as f:
        f.write(simulated_calibration(field).to_toml())
    robot = os.path.join(tmp, "robot.toml")
    with open(robot, "w") as f:
        f.write(f"[filter]\nparticles = {particles}\n")
    extra = ("--calibration", cal, "--config", robot, "--task", "figure-8")
    url = LOOP_SIM_URL + ("&camera=frames" if frames else "")
    sim = _onboard(url, cycles, tmp, "sim", extra)
    log = os.path.join(tmp, "sim.log")
    replay = _onboard(f"replay://{log}", None, tmp, "replay", ("--config", robot))
    return sim, replay, log, robot


def count_loop_instructions(log, robot, cycles, tmp, quiet=False):
    """Instructions per whole cycle: callgrind of the recorded log replayed once and twice over
    (`replay://log?loop=2`), telemetry and recording on; the difference is one whole pass."""
    def cmd(n):
        return [sys.executable, "-m", "onboard", "--hal", f"replay://{log}?loop=2", "--fast", "--quiet",
                "--telemetry", "tcp://127.0.0.1:*", "--record", os.path.join(tmp, "cg.log"), "--force",
                "--config", robot, "--cycles", str(n)]

    return differenced(cmd, cycles, quiet=quiet)


VISION_BUDGET = 1.0e6  # instructions per rendered 208x160 frame (the real-frame budget issue's target)
REAL_VISION_MEDIAN_BUDGET = 2.5e6  # instructions per real cluttered frame, the median over frames
REAL_VISION_WORST_BUDGET = 4.0e6  # and on the worst frame
REAL_TABLE = "tightnnmc.cal"  # rUNSWift's colour table the real frames are counted with
VISION_FRAMES = 60  # the fixed input: frames rendered at seeded random poses


def vision_input(n=VISION_FRAMES, seed=INPUT_SEED):
    """(field, vision, [(frame, pan, pose)]): a fixed, seeded set of rendered frames."""
    from hal.sim.render import Renderer
    from onboard.vision.detector import default_vision

    field = load_field()
    renderer, rng = Renderer(field), np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        pose = (rng.uniform(-2.0, 2.0), rng.uniform(-1.3, 1.3), rng.uniform(-np.pi, np.pi))
        pan = float(rng.uniform(-1.3, 1.3))
        frames.append((renderer.frame(pose, pan, 0.0, rng), pan, pose))
    return field, default_vision(field), frames


def real_frames():
    """(frame paths, colour table path) of the real ERS-7 frames beside the project
    (tools.common.shared_data "aibo": every .png, with rUNSWift's REAL_TABLE), None when absent."""
    from tools.common import shared_data

    folder = shared_data("aibo")
    if folder is None or not (folder / REAL_TABLE).is_file():
        return None
    paths = sorted(str(p) for p in folder.glob("*.png"))
    return (paths, str(folder / REAL_TABLE)) if paths else None


def count_vision_per_frame(paths, table=None):
    """Instructions of vision on each frame file alone: callgrind of `bench --vision --cycles`
    over that frame 2 and 4 times, differenced (start-up and table loading cancel), pinned."""
    from tools.instruction_counts import callgrind_totals

    def cmd(path, n):
        return [sys.executable, "-m", "tools.cli", "bench", "--vision", "--cycles", str(n), "--frames", path] + \
            (["--table", table] if table else [])

    totals = callgrind_totals([cmd(p, n) for p in paths for n in (2, 4)])
    return [(totals[2 * k + 1] - totals[2 * k]) / 2 for k in range(len(paths))]


def real_frame_log(log, out, paths, table):
    """`log`, a recording of rendered frames, with each frame record's pixels replaced by the
    real frames in turn and the header's colour table by `table` (a file or a rUNSWift .cal):
    the whole cycle on real pixels, with the same odometry and clock."""
    from onboard.logs.log_format import LogReader, LogWriter
    from onboard.vision.detector import frame_record
    from tools.commands.vision_cmd import load_table
    from tools.frames import read_frame

    frames = [read_frame(p) for p in paths]
    reader = LogReader(log)
    writer = LogWriter(out)
    writer.write(dict(reader.header, colour_table=load_table(table).to_bytes()))
    k = 0
    for rec in reader:
        if rec["type"] == "frame":
            rec = frame_record(rec["t"], frames[k % len(frames)], rec.get("pan", 0.0), rec.get("tilt", 0.0))
            k += 1
        writer.write(rec)
    writer.close()
    return k


def file_input(paths, table=None):
    """(field, vision, [(frame, 0, None)]) of frames from files (tools.frames), with a colour table
    (a file or a rUNSWift .cal) or the simulator's."""
    from onboard.vision.detector import SIM_COLOUR_TABLE, Vision
    from tools.commands.vision_cmd import load_table
    from tools.frames import read_frame

    field = load_field()
    return field, Vision(field, load_table(table or SIM_COLOUR_TABLE)), [(read_frame(p), 0.0, None) for p in paths]
