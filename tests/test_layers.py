"""The package layers: what runs on the robot imports only what the robot has;
inside a package, sub-packages (one per concern) never import each other in a
circle, and no module import graph has a cycle."""

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("onboard", "hal", "calib", "tools")
ROBOT_THIRD_PARTY = {"numpy", "serial", "zmq", "msgpack"}  # numpy, pyserial, pyzmq, msgpack
FORBIDDEN = {"onboard": {"tools", "calib", "scipy", "matplotlib", "tqdm"},
             "hal": {"tools", "calib", "scipy", "matplotlib", "tqdm"},
             "calib": {"tools"}}
# sub-package -> the sub-packages (and shared top-level modules) it may import; shared modules import none of these
ONBOARD_LAYERS = {
    "filter": set(),
    "logs": set(),
    "landmarks": {"filter", "logs"},
    "vision": {"landmarks", "logs"},
    "laser": {"filter", "logs"},
    "behaviour": set(),
    "runtime": {"filter", "logs", "landmarks", "vision", "laser", "behaviour"},
    "deploy": {"runtime", "landmarks", "vision", "laser", "logs"},  # checks and installs what the runtime runs
}
SIMULATORS = ("hal.sim",)


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path):
    """Every module `path` imports, at module level or inside functions (absolute names)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module
            for a in node.names:  # `from pkg import module`
                yield f"{node.module}.{a.name}"


def _graph():
    """Our modules and the ones of ours each imports."""
    files = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    return {m: {i for i in _imports(p) if i in files and i != m} for m, p in files.items()}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layers(package):
    stdlib = set(sys.stdlib_module_names)
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in {n.split(".")[0] for n in _imports(path)}:
            assert name not in FORBIDDEN[package], f"{path.relative_to(ROOT)} imports {name}"
            if package in ("onboard", "hal"):
                assert name in stdlib | ROBOT_THIRD_PARTY | {"onboard", "hal"}, \
                    f"{path.relative_to(ROOT)} imports {name}, which the robot does not have"


def _cycles(graph):
    """The strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles_between_modules():
    assert _cycles(_graph()) == []


def _subpackage(module):
    """onboard.landmarks.field -> onboard.landmarks; onboard.errors (a shared module) -> onboard."""
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 or (ROOT / Path(*parts)).is_dir() else parts[0]


def test_no_two_sub_packages_import_each_other():
    graph = {}
    for m, deps in _graph().items():
        if m.endswith("__main__"):
            continue  # an entry point, not a part
        graph.setdefault(_subpackage(m), set()).update(_subpackage(d) for d in deps if _subpackage(d) != _subpackage(m))
    assert _cycles(graph) == []


def test_onboard_sub_packages_keep_their_layers():
    for m, deps in _graph().items():
        if not m.startswith("onboard.") or m == "onboard.__main__":
            continue
        mine = m.split(".")[1]
        for d in deps:
            if not d.startswith("onboard.") or d.count(".") < 2 and not (ROOT / Path(*d.split("."))).is_dir():
                if d.startswith("hal."):
                    assert mine == "runtime", f"{m} imports {d}: only the runtime opens HAL backends"
                continue  # a shared top-level module (errors, angles, tomlconf, resources...) or a library
            theirs = d.split(".")[1]
            if theirs == mine:
                continue
            if mine in ONBOARD_LAYERS:
                assert theirs in ONBOARD_LAYERS[mine], f"{m} imports {d}: {mine}/ may use {sorted(ONBOARD_LAYERS[mine])}"
            else:  # a shared top-level module uses no sub-package
                pytest.fail(f"{m} (shared) imports {d}")


def test_the_runtime_runs_with_the_simulators_blocked(tmp_path):
    """The robot's runtime never needs the simulators (nor tools/, scipy, matplotlib):
    a replay through it runs with every one of them made unimportable."""
    from conftest import record_run

    log = tmp_path / "run.log"
    record_run(["--hal", "sim://?seed=2&scenario=figure-8"], 60, log)
    script = textwrap.dedent(f"""
        import sys
        BLOCKED = ("hal.sim", "tools", "calib", "scipy", "matplotlib")

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.startswith(BLOCKED):
                    raise ImportError(f"blocked: {{name}}")
                return None

        sys.meta_path.insert(0, Block())
        from onboard.runtime.launcher import main
        code = main(["--hal", "replay://{log}", "--fast", "--telemetry", "none", "--quiet"])
        assert not [m for m in sys.modules if m.startswith(BLOCKED)]
        sys.exit(code)
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "bad records 0" in res.stdout


def test_the_cli_help_imports_no_simulator_nor_plotting():
    script = textwrap.dedent("""
        import sys
        from tools.cli import main
        try:
            main(["--help"])
        except SystemExit:
            pass
        print(" ".join(m for m in sys.modules if m.startswith(("hal.sim", "scipy", "matplotlib", "tools.commands",
                                                               "tools.experiments", "tools.viewer"))), file=sys.stderr)
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "COMMAND" in res.stdout and res.stderr.strip() == "", res.stderr
