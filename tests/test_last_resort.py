"""Errors that do not hide bugs: bad records are the documented, typed errors and
count as bad records; a bug in our own code is caught by the last resort,
counted apart, written once to the log and telemetry, and the loop keeps its rate."""

import numpy as np

from conftest import FakeClock, driver_of, record_run
from hal.base import Backend
from onboard.behaviour.behaviour import BehaviourConfig
from onboard.landmarks.config import FilterConfig
from onboard.landmarks.localizer import Localizer
from onboard.logs.log_format import read_log
from onboard.runtime.config import RuntimeConfig
from onboard.runtime.loop import Outputs, Runtime
from onboard.runtime.recorder import Recorder


class Crowd(Backend):
    """A camera frame with 49 ranged sightings: one more than the landmark history holds."""

    def __init__(self, field):
        self.field, self.k = field, 0

    def poll(self):
        self.k += 1
        t = self.k / 30.0
        lm = self.field.landmarks
        obs = [{"landmark": lm[i % len(lm)].id, "bearing": 0.01 * i, "distance": 1.0 + 0.01 * i,
                "confidence": 0.5 + 0.01 * i} for i in range(49)]
        return [{"type": "odometry", "t": t, "dx": 0.0, "dy": 0.0, "dtheta": 0.0},
                {"type": "landmarks", "t": t, "observations": obs}]


def test_a_frame_with_more_sightings_than_the_history_holds(field):
    assert FilterConfig().landmark_history.capacity == 48
    clock = FakeClock()
    rt = Runtime(Crowd(field), driver_of(Localizer(field, FilterConfig(particles=100))), RuntimeConfig(telemetry=""),
                 BehaviourConfig(), clock=clock, sleep=clock.sleep)
    stats = rt.run(cycles=10)
    assert stats["frames"] == 10 and stats["bad_records"] == 0 and stats["internal_errors"] == 0
    history = rt.loc.history
    assert len(history) == 48  # the 48 most confident of the 49
    assert history.conf[history.valid].min() > 0.5  # the least confident one (0.5) was the one left out


def test_a_bug_in_a_model_function_is_counted_logged_and_surfaced(field, monkeypatch, tmp_path):
    """A deliberate bug in the sensor model: every landmark update raises. The loop
    goes on at its rate, counts each, writes the traceback once to the log and to
    telemetry, and the odometry keeps moving the particles."""
    import onboard.landmarks.localizer as localizer_module

    def broken(*a, **k):
        raise ZeroDivisionError("a deliberate bug")

    monkeypatch.setattr(localizer_module, "rows_likelihood", broken)
    published = []

    class Telemetry:
        def serve(self):
            pass

        def counters(self):
            return {}

        def publish(self, topic, payload, t):
            published.append((topic, payload))

        def close(self):
            pass

    log = tmp_path / "bug.log"
    from hal.registry import open_backend

    clock = FakeClock()
    recorder = Recorder(str(log), {"type": "header", "t": 0.0, "version": 1, "field": "paper"})
    rt = Runtime(open_backend("sim://?seed=3", field=field), driver_of(Localizer(field, FilterConfig(particles=100))),
                 RuntimeConfig(telemetry="", task="figure-8"), BehaviourConfig(),
                 Outputs(telemetry=Telemetry(), recorder=recorder), clock=clock, sleep=clock.sleep)
    stats = rt.run(cycles=90)
    rt.close()
    assert stats["cycles"] == 90 and stats["overruns"] == 0  # the rate held
    assert stats["internal_errors"] >= 20 and stats["bad_records"] == 0  # every frame with sightings; not a bad record
    assert "ZeroDivisionError" in rt.driver.errors.last and "a deliberate bug" in rt.driver.errors.last
    errors = [r for r in read_log(log) if r["type"] == "error"]
    assert len(errors) == 1 and "ZeroDivisionError: a deliberate bug" in errors[0]["traceback"]  # once, in full
    assert [p["error"] for topic, p in published if topic == "error"] == [errors[0]["error"]]
    assert np.isfinite(rt.loc.pf.pose).all() and rt.loc.stats.odometry == 90  # odometry still moves the particles


def test_a_bug_in_the_behaviour_stops_the_robot_not_the_loop(field, monkeypatch):
    clock = FakeClock()
    rt = Runtime(open_backend_sim(field), driver_of(Localizer(field, FilterConfig(particles=100))),
                 RuntimeConfig(telemetry="", task="figure-8"), BehaviourConfig(), clock=clock, sleep=clock.sleep)
    monkeypatch.setattr(rt.task, "command", lambda pose: 1 / 0)
    stats = rt.run(cycles=30)
    assert stats["cycles"] == 30 and stats["internal_errors"] == 30 and stats["frames"] == 30
    assert rt.backend.command == (0.0, 0.0, 0.0)  # no trustworthy command: it stands


def open_backend_sim(field):
    from hal.registry import open_backend

    return open_backend("sim://?seed=3", field=field)


def test_a_recorded_bug_replays_the_same(tmp_path, monkeypatch, capsys):
    """The last resort is the driver's, so a replay of a run with a bug meets it at
    the same records and still reproduces the estimates."""
    import onboard.landmarks.localizer as localizer_module
    from tools.cli import main

    real = localizer_module.triangulate
    calls = {"n": 0}

    def sometimes(*a, **k):  # fails on every 3rd reseed, deterministically
        calls["n"] += 1
        if calls["n"] % 3 == 0:
            raise IndexError("a deliberate bug")
        return real(*a, **k)

    monkeypatch.setattr(localizer_module, "triangulate", sometimes)
    log = tmp_path / "run.log"
    live, stats = record_run(["--hal", "sim://?seed=2&scenario=figure-8"], 150, log)
    assert stats["internal_errors"] > 5
    calls["n"] = 0
    assert main(["replay", str(log), "--verify"]) == 0
    out = capsys.readouterr().out
    assert "internal errors caught" in out and "estimates match" in out
