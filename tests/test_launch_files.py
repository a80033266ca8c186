"""The packages' ``.launch.yaml`` files, checked here where ``ros2 launch`` is not installed: each
parses, is installed to share/<pkg>/launch, starts only installed executables, and sets only
parameters its node declares, with values of the declared types once the launch arguments'
defaults are substituted (rclpy refuses a parameter of another type at start-up)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros_ws" / "install"
LAUNCH_FILES = sorted(REPO.glob("src/*/launch/*.launch.yaml"))
EXAMPLE_LAUNCH_FILES = sorted(REPO.glob("examples/*/*.launch.yaml"))  # the worked examples' (docs/own_robot.md)
EXPECTED = {"vibr_learner": {"train", "sim_policy", "rig_policy", "record"}, "vibr_sim": {"sim"}}
NODE_KEYS = {"pkg", "exec", "name", "namespace", "output", "param", "remap", "args"}
_SUBSTITUTION = re.compile(r"\$\((?P<kind>[\w-]+) (?P<arg>[^)]*)\)")
REQUIRED_ARG = "/path/to/value"  # stands in for an argument without a default


def declared_parameters(pkg: str, exe: str) -> dict[str, type]:
    """The parameters a node declares, with their types (from the node's parameter dataclass)."""
    import importlib

    import vibr_params

    tables = {("vibr_sim", "sim"): "vibr_sim.node:SimParameters",
              ("vibr_learner", "policy"): "vibr_learner.serving.parameters:PolicyParameters",
              ("vibr_learner", "record"): "vibr_learner.nodes.recorder:RecordParameters",
              ("vibr_learner", "train"): "vibr_learner.training.config:TrainConfig"}
    assert (pkg, exe) in tables, f"no table of the parameters of {pkg} {exe}: add it to this test"
    module, _, name = tables[pkg, exe].partition(":")
    return {s.name: s.kind for s in vibr_params.specs(getattr(importlib.import_module(module), name))}


def substitute(text: Any, args: dict[str, str]) -> Any:
    """``$(var name)`` with the argument's default and ``$(find-pkg-share pkg)`` with the
    install's share folder, then the value typed as launch types it (YAML)."""
    if not isinstance(text, str):
        return text

    def one(match: re.Match) -> str:
        kind, arg = match["kind"], match["arg"].strip()
        if kind == "var":
            assert arg in args, f"$(var {arg}) names no declared launch argument"
            return args[arg]
        if kind == "find-pkg-share":
            share = INSTALL / arg / "share" / arg
            assert share.is_dir(), f"$(find-pkg-share {arg}): {share} is not installed"
            return str(share)
        raise AssertionError(f"substitution $({kind} ...) is not checked by this test")

    value = _SUBSTITUTION.sub(one, text)
    return yaml.safe_load(value) if value else value


def fits(value: Any, declared: type) -> bool:
    if declared is float:  # rclpy takes no integer for a double parameter
        return isinstance(value, float)
    if declared is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if declared is list:
        return isinstance(value, list)
    return isinstance(value, declared)


def launch_nodes(path: Path, overrides: dict[str, str] | None = None) -> list[tuple[dict, dict[str, Any]]]:
    """Each node of the launch file with its parameters as set there, the arguments at their
    defaults (or ``overrides``, as ``name:=value`` on the command line gives them)."""
    args, nodes = {}, []
    for action in yaml.safe_load(path.read_text())["launch"]:
        ((kind, body),) = action.items()
        if kind == "arg":
            args[body["name"]] = str(body.get("default", REQUIRED_ARG))
        elif kind == "node":
            nodes.append(body)
    args.update(overrides or {})
    return [(node, {e["name"]: substitute(e["value"], args) for e in node.get("param", [])}) for node in nodes]


def test_the_rig_launch_file_brings_the_policy_node_up_unconfigured_and_the_others_start_it():
    """Beside a robot an operator (or autostart:=true) activates the policy node; beside a
    simulator it starts as a plain node does (autostart's default)."""
    from vibr_learner.serving.parameters import PolicyParameters

    def autostart(name: str, overrides: dict[str, str] | None = None) -> list[bool]:
        path = REPO / "src" / "vibr_learner" / "launch" / f"{name}.launch.yaml"
        return [params.get("autostart", PolicyParameters().autostart) for node, params in launch_nodes(path, overrides)
                if (node["pkg"], node["exec"]) == ("vibr_learner", "policy")]

    assert autostart("rig_policy") == [False]
    assert autostart("rig_policy", {"autostart": "true"}) == [True]
    assert autostart("sim_policy") == [True] and PolicyParameters().autostart is True


TRAIN_LAUNCH_FILES = [p for p in LAUNCH_FILES + EXAMPLE_LAUNCH_FILES if p.name == "train.launch.yaml"]
PIXEL_PARAMETERS = ("task", "observers", "cameras", "split", "image_size", "quality", "seed", "mode")


def launched_simulator_and_learner(path: Path, preset: str) -> tuple[dict[str, Any], Any]:
    """The launch file's simulator as it renders once the learner has reset it (the sim's
    defaults, the file's parameters, then the learner's reset request) and the learner's
    resolved TrainConfig, with ``preset:=<preset>``."""
    from vibr_learner.training.config import from_mapping
    from vibr_learner.training.ros_environment import reset_request
    from vibr_sim.node import SimParameters

    nodes = {node["exec"]: params for node, params in launch_nodes(path, {"preset": preset})}
    assert {"sim", "train"} <= set(nodes), f"{path.name} starts no simulator and learner"
    config = from_mapping(nodes["train"]).resolve(cuda_available=False)
    sim = {name: getattr(SimParameters(), name) for name in PIXEL_PARAMETERS} | nodes["sim"]
    request = reset_request(config.image_size)
    if request.image_size:
        sim["image_size"] = int(request.image_size)
    return sim, config


@pytest.mark.parametrize("preset", ["cpu", "smoke", "paper"])
@pytest.mark.parametrize("path", TRAIN_LAUNCH_FILES, ids=lambda p: f"{p.parts[-3]}/{p.name}")
def test_a_train_launch_files_simulator_renders_as_trains_own_simulator_does(path: Path, preset: str):
    """What pixels the policy learns from: those of ``ros2 run vibr_learner train``'s own
    simulator under the same preset (the cpu and smoke presets train at 64 px; a simulator left
    at its 84 px would be shrunk by the learner, other pixels than its own simulators' and
    evaluate's)."""
    from vibr_learner.training.own_simulators import simulator_parameters

    sim, config = launched_simulator_and_learner(path, preset)
    own = {name: yaml.safe_load(value) for name, value in simulator_parameters(config, config.seed).items()}
    assert {n: sim[n] for n in PIXEL_PARAMETERS} == {n: own[n] for n in PIXEL_PARAMETERS}
    assert sim["image_size"] == config.image_size == {"cpu": 64, "smoke": 64, "paper": 84}[preset]


def test_each_package_has_its_launch_files_installed():
    assert {(p.parts[-3], p.name.removesuffix(".launch.yaml")) for p in LAUNCH_FILES} == {
        (pkg, name) for pkg, names in EXPECTED.items() for name in names}
    for path in LAUNCH_FILES:
        pkg = path.parts[-3]
        installed = INSTALL / pkg / "share" / pkg / "launch" / path.name
        assert installed.is_file(), f"{path.name} is not installed to {installed.parent} (setup.py data_files)"


@pytest.mark.parametrize("path", LAUNCH_FILES + EXAMPLE_LAUNCH_FILES, ids=lambda p: f"{p.parts[-3]}/{p.name}")
def test_launch_file_starts_installed_nodes_with_declared_parameters(path: Path):
    document = yaml.safe_load(path.read_text())
    assert list(document) == ["launch"], f"{path.name}: a launch file has one top-level key, launch"
    actions = document["launch"]
    args = {}
    nodes = []
    for action in actions:
        ((kind, body),) = action.items()
        if kind == "arg":
            assert body.get("description"), f"{path.name}: argument {body['name']} has no description"
            args[body["name"]] = str(body.get("default", REQUIRED_ARG))
        elif kind == "node":
            nodes.append(body)
        else:
            raise AssertionError(f"{path.name}: action {kind!r} is not checked by this test")
    assert nodes, f"{path.name} starts no node"
    for node in nodes:
        assert set(node) <= NODE_KEYS, f"{path.name}: unknown node keys {set(node) - NODE_KEYS}"
        pkg, exe = node["pkg"], node["exec"]
        executable = INSTALL / pkg / "lib" / pkg / exe
        assert executable.is_file(), f"{path.name}: {pkg} {exe} is not installed ({executable})"
        declared = declared_parameters(pkg, exe)
        for entry in node.get("param", []):
            assert set(entry) == {"name", "value"}, f"{path.name}: parameter entry {entry} is not name/value"
            name, value = entry["name"], substitute(entry["value"], args)
            assert name in declared, f"{path.name}: {pkg} {exe} declares no parameter {name!r}"
            assert fits(value, declared[name]), (
                f"{path.name}: {pkg} {exe} parameter {name} = {value!r} ({type(value).__name__}) is not a "
                f"{declared[name].__name__}")
        for remap in node.get("remap", []):
            assert set(remap) == {"from", "to"}
        substitute(node.get("namespace", ""), args)
        substitute(node.get("args", ""), args)
