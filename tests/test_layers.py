"""The package layers: what runs on the robot imports only what the robot has."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROBOT_THIRD_PARTY = {"numpy", "serial", "zmq", "msgpack"}  # numpy, pyserial, pyzmq, msgpack
FORBIDDEN = {"onboard": {"tools", "calib", "scipy", "matplotlib", "tqdm"},
             "hal": {"tools", "calib", "scipy", "matplotlib", "tqdm"},
             "calib": {"tools"}}


def _imports(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0]


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layers(package):
    import sys

    stdlib = set(sys.stdlib_module_names)
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path):
            assert name not in FORBIDDEN[package], f"{path.relative_to(ROOT)} imports {name}"
            if package in ("onboard", "hal"):
                assert name in stdlib | ROBOT_THIRD_PARTY | {"onboard", "hal"}, \
                    f"{path.relative_to(ROOT)} imports {name}, which the robot does not have"
