"""The codebase's structure, checked from its source (docs/design.md, "Layers"):

- layers point one way: spm_sim (plant) <- aec_node (controllers) <- spm_runtime (ROS 2
  runtime) <- spm_analysis (analysis); a module imports only from its own layer or below;
- ROS client libraries and message packages are imported in spm_runtime only;
- no import cycles between the project's modules;
- imports sit at the top of a module, not hidden in functions (the one optional dependency
  excepted, named below);
- the 1-based/0-based machine-id conversion is written in spm_sim/interface.py only;
- the restated status/state codes equal the spm_msgs constants;
- no product module much over 500 lines without a reason written at its top.
Imports are read with ast from the files themselves (no module is imported to find them).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = {"spm_sim": 1, "aec_node": 2, "spm_runtime": 3, "spm_analysis": 4}
ROS_MODULES = ("rclpy", "rosgraph_msgs", "spm_msgs", "std_msgs", "builtin_interfaces",
               "rcl_interfaces", "rosidl_runtime_py")
# (module, imported name) pairs allowed inside a function, with the reason
LAZY_IMPORTS = {("spm_analysis.mcap_reader", "rosbags.typesys"):
                "rosbags is a test-only dependency, loaded only for decoder='rosbags'",
                ("spm_sim.sparse_lu", "kvxopt"):
                "kvxopt (GPL-3.0+) is optional, loaded only when a run factors with KLU"}
MAX_LINES = 500


def product_modules() -> dict[str, Path]:
    out = {}
    for package in LAYERS:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


MODULES = product_modules()


def imports(path: Path) -> list[tuple[str, bool]]:
    """(imported module, at module level?) of every import statement of a file; relative
    imports resolved against the file's package."""
    module = ".".join(path.relative_to(REPO).with_suffix("").parts)
    package = module.rsplit(".", 1)[0] if path.name != "__init__.py" else module[:-9]
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, id(node) in top) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            if name == "__future__":
                continue
            found.append((name, id(node) in top))
            # "from pkg import module" names a module too
            found += [(f"{name}.{a.name}", id(node) in top) for a in node.names
                      if f"{name}.{a.name}" in MODULES]
    return found


def layer(module: str) -> int | None:
    return LAYERS.get(module.split(".")[0])


def test_every_layer_imports_only_its_own_layer_or_below():
    wrong = []
    for name, path in MODULES.items():
        for imported, _ in imports(path):
            if layer(imported) is not None and layer(imported) > layer(name):
                wrong.append(f"{name} imports {imported}")
    assert wrong == []


def test_ros_is_imported_in_the_runtime_layer_only():
    wrong = [f"{name} imports {imported}" for name, path in MODULES.items()
             if not name.startswith("spm_runtime")
             for imported, _ in imports(path) if imported.split(".")[0] in ROS_MODULES]
    assert wrong == []
    # and the runtime does use it: the check is not vacuous
    assert any(i.startswith("rclpy") for i, _ in imports(MODULES["spm_runtime.simulator_node"]))


def test_there_is_no_import_cycle():
    graph = {name: {i for i, _ in imports(path) if i in MODULES and i != name}
             for name, path in MODULES.items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join([*stack[stack.index(nxt):], nxt]))
            elif nxt not in state:
                visit(nxt, [*stack, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert cycles == []
    assert sum(len(v) for v in graph.values()) > 50  # the graph was read


def test_imports_are_at_module_level():
    hidden = [(name, imported) for name, path in MODULES.items()
              for imported, at_top in imports(path)
              if not at_top and (name, imported) not in LAZY_IMPORTS]
    assert hidden == []


def test_machine_id_conversion_is_written_in_the_interface_module_only():
    pattern = re.compile(r"(machine\w*|\bj|\bunit|position|index)\)?\s*[+-]\s*1\b(?!\s*\))|"
                         r"machine_\{[^}]*[+-]\s*1")
    found = []
    for name, path in MODULES.items():
        if name == "spm_sim.interface":
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.search(line.split("#", 1)[0]):
                found.append(f"{path.relative_to(REPO)}:{k}: {line.strip()}")
    assert found == []
    interface = MODULES["spm_sim.interface"].read_text()
    assert "int(position) + 1" in interface and "int(self) - 1" in interface


def test_status_and_state_codes_equal_the_message_constants():
    from spm_msgs.msg import ExcitationCommand, SimulatorStatus

    from spm_sim import interface

    for name in ("STATUS_OK", "STATUS_HELD", "STATUS_ZERO", "STATUS_NOT_READY"):
        assert getattr(interface, name) == getattr(ExcitationCommand, name), name
    for name in ("STATE_WAITING", "STATE_RUNNING", "STATE_DONE", "STATE_DIVERGED",
                 "STATE_ERROR"):
        assert getattr(interface, name) == getattr(SimulatorStatus, name), name
    from spm_msgs.msg import ControllerStatus

    for name in ("ESTIMATOR_NONE", "ESTIMATOR_TRACKING", "ESTIMATOR_PREDICTING",
                 "ESTIMATOR_OUTLIER", "ESTIMATOR_RESET", "ESTIMATOR_DIVERGED"):
        assert getattr(interface, name) == getattr(ControllerStatus, name), name
    assert set(interface.STATE_NAMES) == {interface.STATE_WAITING, interface.STATE_RUNNING,
                                          interface.STATE_DONE, interface.STATE_DIVERGED,
                                          interface.STATE_ERROR}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_are_small_or_say_why_not(name):
    text = MODULES[name].read_text()
    lines = text.count("\n")
    if lines > MAX_LINES + 50:
        head = ast.get_docstring(ast.parse(text)) or ""
        assert "Longer than" in head, f"{name}: {lines} lines and no reason at its top"
