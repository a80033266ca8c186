"""Each ROS package declares what its code imports: ROS packages and rosdep-keyed Python
libraries in its package.xml, pip-only libraries pinned in ros_ws/requirements.txt; and the
constraints file pins every one of those pins at the same version."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# Import name -> the rosdep key package.xml declares (ROS packages are their own key).
ROSDEP = {"numpy": "python3-numpy", "yaml": "python3-yaml", "cv2": "python3-opencv",
          "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "zstandard": "python3-zstandard",
          "scipy": "python3-scipy"}
# Import name -> the pip distribution pinned in ros_ws/requirements.txt (no rosdep key for them).
PIP = {"torch": "torch", "triton": "torch", "mcap": "mcap", "mcap_ros2": "mcap-ros2-support",
       "rliable": "rliable", "dm_control": "dm-control", "mujoco": "mujoco", "tensorboard": "tensorboard",
       "skvideo": "scikit-video", "skimage": "scikit-image", "PIL": "pillow", "onnx": "onnx"}
ROS = {"rclpy", "ament_index_python", "builtin_interfaces", "rcl_interfaces", "sensor_msgs", "std_msgs",
       "diagnostic_msgs", "vibr_msgs", "vibr_interface", "vibr_params", "vibr_sim", "vibr_learner", "launch",
       "launch_ros"}


def imported_modules(package_dir: Path) -> set[str]:
    """Top-level names of every absolute import in the package's Python files."""
    names: set[str] = set()
    for path in package_dir.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"__future__"}


def declared(package_xml: Path) -> set[str]:
    root = ET.parse(package_xml).getroot()
    return {e.text.strip() for e in root if e.tag in ("depend", "exec_depend", "build_depend") and e.text}


def pins(name: str) -> dict[str, str]:
    """Distribution (lower case, extras dropped) -> version, of each ``==`` line of ros_ws/<name>."""
    text = (REPO / "ros_ws" / name).read_text()
    return {m.group(1).lower(): m.group(2)
            for m in re.finditer(r"^([A-Za-z0-9_.-]+)(?:\[[^]]*\])?==([^\s;#]+)", text, re.M)}


def pinned() -> set[str]:
    return set(pins("requirements.txt"))


def test_the_constraints_pin_each_requirement_at_its_version():
    """requirements.txt is what we ask for, constraints.txt the whole verified environment made
    from it: a version changed in one and not the other is caught here, before an install."""
    constraints = pins("constraints.txt")
    differ = {name: (version, constraints.get(name)) for name, version in pins("requirements.txt").items()
              if constraints.get(name) != version}
    assert not differ, f"requirements.txt vs constraints.txt (make the latter again, as its header says): {differ}"


@pytest.mark.parametrize("package", ["vibr_interface", "vibr_params", "vibr_learner", "vibr_sim"])
def test_every_import_is_declared_in_package_xml_or_pinned(package):
    src = REPO / "src" / package
    imports = imported_modules(src / package)
    unknown = imports - ROS - set(ROSDEP) - set(PIP)
    assert not unknown, f"{package} imports {sorted(unknown)}: add them to this test's tables and declare them"
    keys = declared(src / "package.xml")
    missing = sorted({ROSDEP.get(name, name) for name in imports if name in ROS or name in ROSDEP} - keys - {package})
    assert not missing, f"{package}/package.xml does not declare {missing}"
    unpinned = sorted({PIP[name] for name in imports if name in PIP} - pinned())
    assert not unpinned, f"ros_ws/requirements.txt does not pin {unpinned}"


# --- vibr_learner's rooms (docs/architecture.md): imports run one way, and no private name crosses a module -----

LEARNER = REPO / "src" / "vibr_learner" / "vibr_learner"
# Room -> the rooms (and top-level modules) it may import; every import counts, in functions and
# TYPE_CHECKING blocks too.
ROOMS = {"observations": set(), "agent": set(), "episodes": {"observations"},
         "training": {"agent", "observations", "episodes", "cpu_threads"},
         "serving": {"observations", "training"}, "evaluation": {"training", "agent", "observations"},
         "nodes": {"training", "serving", "episodes", "cpu_threads"}, "cpu_threads": set(),
         "__init__": {"cpu_threads"}}


def learner_imports() -> dict[str, set[str]]:
    """Module (dotted, under vibr_learner) -> the vibr_learner modules and packages it imports."""
    graph: dict[str, set[str]] = {}
    for path in LEARNER.rglob("*.py"):
        parts = list(path.relative_to(LEARNER).with_suffix("").parts)
        package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
        name = ".".join(parts if parts[-1] != "__init__" else parts[:-1] or ["__init__"])
        found = graph.setdefault(name, set())
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                base = (package[:len(package) - node.level + 1] if node.level else [])
                module = ".".join(base + (node.module.split(".") if node.module else []))
                module = module if node.level else module.removeprefix("vibr_learner").lstrip(".")
                if node.level or (node.module or "").split(".")[0] == "vibr_learner":
                    found |= {module} | {f"{module}.{a.name}".strip(".") for a in node.names}
            elif isinstance(node, ast.Import):
                found |= {a.name.removeprefix("vibr_learner.") for a in node.names
                          if a.name.startswith("vibr_learner.")}
    return graph


def test_the_rooms_import_only_the_rooms_below_them_and_no_module_imports_itself_round_a_circle():
    graph = learner_imports()
    modules = set(graph)

    def existing(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    edges = {m: {t for t in map(existing, targets) if t and t != m} for m, targets in graph.items()}
    assert set(ROOMS) >= {m.split(".")[0] for m in modules}, "a new room: add it to ROOMS and docs/architecture.md"
    wrong = sorted(f"{m} -> {t}" for m, ts in edges.items() for t in ts
                   if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in ROOMS[m.split(".")[0]])
    assert not wrong, f"imports against the rooms' order (docs/architecture.md): {wrong}"

    def circle(start: str) -> list[str] | None:
        stack, seen = [(start, [start])], set()
        while stack:
            node, path = stack.pop()
            for nxt in edges.get(node, ()):
                if nxt == start:
                    return path + [start]
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, path + [nxt]))
        return None

    circles = [c for c in map(circle, sorted(edges)) if c]
    assert not circles, f"import circles: {circles[0]}"


def test_no_module_imports_another_modules_private_name():
    found = []
    for path in LEARNER.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                if private or any(p.startswith("_") and not p.startswith("__") for p in (node.module or "").split(".")):
                    found.append(f"{path.relative_to(LEARNER)}:{node.lineno} {node.module} {private}")
    # mcap_ros2 makes CDR encoders only in its private module: episodes/cdr.py says why.
    assert [f for f in found if not f.startswith("episodes/cdr.py:") or "mcap_ros2._dynamic" not in f] == []
