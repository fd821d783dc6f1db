import functools

import pytest

from onboard.landmarks.field import load_field


class FakeClock:
    """A monotonic clock that only moves when slept on or told to: a loop paced by it
    is deterministic (no wall time leaks into the head pan or the telemetry rates)."""

    def __init__(self, t=1000.0):
        self.t = t
        self.sleeps = 0

    def __call__(self):
        return self.t

    def sleep(self, seconds):
        assert seconds >= 0
        self.sleeps += 1
        self.t += seconds


@pytest.fixture(scope="session")
def field():
    return load_field()


@functools.lru_cache(maxsize=None)
def _calibration():
    from tools.experiments.sim_calibration import simulated_calibration

    return simulated_calibration(load_field())


@pytest.fixture(scope="session")
def calibration():
    """The FA conditions' correction, fitted on a separate simulated calibration run."""
    return _calibration()


def record_run(argv, cycles, log):
    """`legged-mcl run ARGV --record LOG --fast --telemetry none` for `cycles` cycles,
    on a fake clock: (the closed runtime, its stats); runtime.estimates holds its
    per-frame estimates."""

    from onboard.runtime.launcher import build, parse_launch

    runtime, _ = build(parse_launch([*argv, "--record", str(log), "--fast", "--telemetry", "none"]))
    clock = FakeClock()  # deterministic: --fast's virtual clock lets the machine's load into the head's pan
    runtime.clock, runtime.sleep, runtime._t0 = clock, clock.sleep, clock()
    runtime.estimates = []
    stats = runtime.run(cycles=cycles)
    runtime.backend.close()
    runtime.recorder.close(t=runtime.sensor_t)
    return runtime, stats


def replay_estimates(log):
    """The per-frame estimates of `replay://LOG` through the runtime, to its end."""

    from onboard.runtime.launcher import build, parse_launch

    replay, _ = build(parse_launch(["--hal", f"replay://{log}", "--fast", "--telemetry", "none"]))
    replay.estimates = []
    replay.run()
    assert replay.backend.finished and replay.backend.warning is None
    return replay.estimates


def driver_of(localizer):
    """A runtime driver around a localizer built by hand (tests): a landmark
    localizer's field and the simulator's colour table for camera frames."""
    from onboard.runtime.driver import Driver
    from onboard.vision.detector import CameraReader

    if localizer.sensor == "landmarks":
        return Driver(localizer, field=localizer.field, camera=CameraReader(localizer.field))
    return Driver(localizer)


def replay_records(records, cfg, calibration, seed, field=None):
    """The Steps of a simulated run's records (header first) through the landmark
    filter alone (no safety monitor), as `legged-mcl replay` feeds them."""
    from onboard.runtime.driver import sensor_steps
    from onboard.runtime.settings import build_driver, field_from_header, landmark_settings

    it = iter(records)
    header = next(it)
    driver = build_driver(landmark_settings(field or field_from_header(header), cfg, calibration, seed))
    return sensor_steps(driver, it)
