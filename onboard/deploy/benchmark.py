"""The self-benchmark: the whole on-board cycle on this CPU, with the robot's own config.

A bundle carries `bench/bench.log`: a few seconds of the simulator with the
robot's field, camera and particle count, rendered camera frames included
(recorded by the runtime when the bundle was made). The self-benchmark replays
it through the runtime exactly as the robot runs (the driver, vision, the
filter, behaviour, telemetry to a socket, recording to a file) on a virtual
clock, so that it runs as fast as the CPU allows while each stage is timed as
at the real rate; the figures are the loop's own per-stage timings.
"""

import dataclasses
import os
import platform
import tempfile

from onboard.runtime.config import load_robot_config
from onboard.runtime.launcher import Launch, build
from onboard.runtime.machine import cpu_name

STAGES = ("vision", "filter", "total")


def cpu_model() -> str:
    """This CPU's name (onboard.runtime.machine.cpu_name), its architecture and cores."""
    return f"{cpu_name()} ({platform.machine()}, {os.cpu_count()} cores)"


def bench_robot(robot):
    """The robot config a benchmark runs: its filter, vision and loop, none of its devices,
    ports or recordings (the benchmark records to a temporary file of its own)."""
    rt = dataclasses.replace(robot.runtime, camera="", scanner="", control="", record_runs=False,
                             telemetry_secret_key="", telemetry_clients="", realtime_priority=0, cpu_affinity=())
    return dataclasses.replace(robot, runtime=rt)


def self_benchmark(config, bench_log, map_yaml=None) -> dict:
    """Replay `bench_log` through the runtime with robot config `config` (a path);
    the loop's per-stage figures (ms), the frame period and the peak memory."""
    robot = bench_robot(load_robot_config(config))
    with tempfile.TemporaryDirectory(prefix="legged-mcl-bench-") as tmp:
        launch = Launch(robot=robot, robot_given=True, hal=f"replay://{bench_log}", map=map_yaml,
                        telemetry="tcp://127.0.0.1:*", record=os.path.join(tmp, "bench-out.log"), fast=True)
        runtime, _ = build(launch)
        try:
            runtime.run()
        finally:
            runtime.close()
        stats = runtime.stats()
    out = {"cpu": cpu_model(), "cycles": stats["cycles"], "particles": len(runtime.loc.pf.p), "rate_hz": runtime.cfg.rate, "period_ms": round(1e3 / runtime.cfg.rate, 3),
           "cycle_budget": runtime.cfg.cycle_budget, "frames": stats.get("frames", 0),
           "peak_memory_mb": stats["peak_memory_mb"], "bad_records": stats["bad_records"]}
    for stage in STAGES:
        for q in ("median", "p99", "max"):
            out[f"{stage}_ms_{q}"] = stats.get(f"{stage}_ms_{q}", 0.0)
    return out


def verdict(bench) -> tuple:
    """(level, detail) of a self-benchmark against the frame period: PASS inside the
    cycle budget (a share of the period), WARN inside the period, FAIL beyond it."""
    period, share = bench["period_ms"], bench["cycle_budget"]
    budget = period * share
    median, p99 = bench["total_ms_median"], bench["total_ms_p99"]
    margin = 100 * (1 - median / budget)
    vision = f"vision {bench['vision_ms_median']:.2f}, " if bench["vision_ms_median"] > 0 else ""
    detail = (f"whole cycle {median:.2f} ms median, {p99:.2f} ms p99 ({vision}filter "
              f"{bench['filter_ms_median']:.2f} ms at {bench['particles']} particles) against {budget:.2f} ms "
              f"({100 * share:.0f} % of the {period:.1f} ms frame): margin {margin:+.0f} %")
    if median <= budget and p99 <= period:
        return "PASS", detail
    if median <= period:
        return "WARN", detail + "; inside the frame but over the budget left after the walk"
    return "FAIL", detail + "; slower than the frame rate: lower [filter] particles or [runtime] rate"
