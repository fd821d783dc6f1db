"""Issue 9: the control channel is closed by default and, when open, answers
only CURVE clients whose keys the robot lists."""

import threading
import time

import msgpack
import pytest
import zmq

from onboard.runtime.control import request
from onboard.errors import ConfigError
from onboard.runtime.launcher import build, parse_launch
from tools.cli import main


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    for name in ("robot", "laptop", "stranger"):
        assert main(["keys", "--out", str(d), "--name", name]) == 0
    clients = d / "clients"
    clients.mkdir()
    (clients / "laptop.key").write_bytes((d / "laptop.key").read_bytes())  # only the laptop is listed
    return d


def _config(tmp_path, keys, endpoint="tcp://127.0.0.1:*"):
    cfg = tmp_path / "robot.toml"
    cfg.write_text(f'[runtime]\ncontrol = "{endpoint}"\ncontrol_secret_key = "{keys / "robot.key_secret"}"\n'
                   f'control_clients = "{keys / "clients"}"\nrecordings = "{tmp_path / "recordings"}"\n')
    return cfg


@pytest.fixture
def robot(tmp_path, keys):
    """A runtime with the control channel open, looping in a thread."""
    rt, _ = build(parse_launch(["--config", str(_config(tmp_path, keys)), "--hal", "sim://?seed=2",
                                "--telemetry", "none", "--fast"]))
    loop = threading.Thread(target=rt.run, daemon=True)
    loop.start()
    deadline = time.monotonic() + 10
    while rt.cycles == 0 and time.monotonic() < deadline:  # a request may otherwise be served in the first cycle
        time.sleep(0.01)
    yield rt
    rt.stop()
    loop.join(5)
    rt.control.close()
    rt.backend.close()
    if rt.recorder is not None:
        rt.recorder.close()


def test_closed_by_default():
    rt, _ = build(parse_launch(["--hal", "sim://?seed=1", "--telemetry", "none"]))
    assert rt.control is None and rt.cfg.control == ""
    rt.backend.close()


def test_an_open_channel_without_keys_is_refused(tmp_path):
    from onboard.runtime.config import load_robot_config

    cfg = tmp_path / "r.toml"
    cfg.write_text('[runtime]\ncontrol = "tcp://*:5557"\n')
    with pytest.raises(ConfigError, match="control needs control_secret_key"):
        load_robot_config(cfg)


def test_the_listed_client_can_set_the_pose_and_record(robot, keys, tmp_path):
    ep = robot.control.endpoint
    resets, reset = [], robot.loc.reset
    robot.loc.reset = lambda pose=None, *a: (resets.append(pose), reset(pose, *a))
    ok = request(ep, {"cmd": "set_pose", "x": 1.5, "y": -0.5, "theta": 0.3}, keys / "robot.key",
                 keys / "laptop.key_secret", timeout=5)
    assert ok == {"ok": True} and resets == [(1.5, -0.5, 0.3)]
    status = request(ep, {"cmd": "status"}, keys / "robot.key", keys / "laptop.key_secret", timeout=5)
    assert status["ok"] and status["stats"]["cycles"] > 0
    bad = request(ep, {"cmd": "set_condition", "condition": "warp"}, keys / "robot.key", keys / "laptop.key_secret")
    assert bad["ok"] is False and "unknown condition" in bad["error"]
    assert request(ep, {"cmd": "set_condition", "condition": "none"}, keys / "robot.key",
                   keys / "laptop.key_secret")["ok"]
    assert robot.loc.cfg.condition == "none" and robot.loc.history is None
    log = tmp_path / "recordings" / "remote.log"
    start = request(ep, {"cmd": "record_start", "name": "remote"}, keys / "robot.key", keys / "laptop.key_secret")
    assert start == {"ok": True, "path": str(log)}
    time.sleep(0.3)
    stop = request(ep, {"cmd": "record_stop"}, keys / "robot.key", keys / "laptop.key_secret")
    assert stop["ok"] and stop["written"] > 10 and stop["error"] is None
    again = request(ep, {"cmd": "record_start", "name": "remote.log"}, keys / "robot.key", keys / "laptop.key_secret")
    assert again["ok"] is False and "exists" in again["error"]  # never over a file
    assert request(ep, {"cmd": "relocalize"}, keys / "robot.key", keys / "laptop.key_secret")["ok"]
    assert resets[-1] is None  # global localization


def test_a_client_with_an_unlisted_key_gets_nothing_and_changes_nothing(robot, keys):
    resets = []
    robot.loc.reset = lambda *a: resets.append(a)
    reply = request(robot.control.endpoint, {"cmd": "relocalize"}, keys / "robot.key", keys / "stranger.key_secret",
                    timeout=1.0)
    assert reply is None and resets == [] and robot.control.served == 0


def test_a_client_without_curve_gets_nothing(robot):
    resets = []
    robot.loc.reset = lambda *a: resets.append(a)
    s = zmq.Context.instance().socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(robot.control.endpoint)
    s.send(msgpack.packb({"cmd": "relocalize"}))
    assert not s.poll(1000)
    s.close(0)
    assert robot.control.served == 0 and resets == []


def test_the_cli_client(robot, keys, capsys):
    assert main(["control", robot.control.endpoint, "status", "--server-key", str(keys / "robot.key"),
                 "--key", str(keys / "laptop.key_secret")]) == 0
    assert '"ok": true' in capsys.readouterr().out
    assert main(["control", robot.control.endpoint, "status", "--server-key", str(keys / "robot.key"),
                 "--key", str(keys / "stranger.key_secret"), "--timeout", "0.5"]) == 2
    assert "no reply" in capsys.readouterr().err
    assert main(["keys", "--out", str(keys), "--name", "robot"]) == 2  # never overwrites a key
