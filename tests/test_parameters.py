"""Each node's parameters come from one dataclass: its installed YAML file is written from it,
ROS declares exactly its fields with their descriptions, and train's nested agent parameters keep
one spelling (``agent.lr``) as flag, YAML key and ROS parameter, while the old flat names are told
their new ones and an old run directory still resumes."""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path

import pytest
import yaml

import vibr_params

REPO = Path(__file__).resolve().parents[1]
NODES = {  # dataclass -> the YAML file installed to share/<package>/config/
    "vibr_sim.node:SimParameters": "src/vibr_sim/config/sim.yaml",
    "vibr_learner.serving.parameters:PolicyParameters": "src/vibr_learner/config/policy.yaml",
    "vibr_learner.nodes.recorder:RecordParameters": "src/vibr_learner/config/record.yaml",
    "vibr_learner.training.config:TrainConfig": "src/vibr_learner/config/train.yaml",
}


def load(path: str) -> type:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("dataclass_path", NODES)
def test_the_installed_yaml_is_written_from_the_dataclass(dataclass_path):
    cls, path = load(dataclass_path), REPO / NODES[dataclass_path]
    assert path.read_text() == vibr_params.render_yaml(cls(), cls.YAML_HEADER), (
        f"{path} differs from {dataclass_path}: python -m vibr_params {dataclass_path} {NODES[dataclass_path]}")
    # What ROS reads from it (nested mappings as dotted names) is every default, nothing else.
    values = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    assert vibr_params.replace(cls(), values) == cls()
    unset = {s.name for s in vibr_params.specs(cls) if s.default is None or s.default == []}
    assert set(vibr_params.flatten(values)) == set(vibr_params.names(cls)) - unset


def test_a_nested_dataclass_is_dotted_parameters():
    from vibr_learner.training.config import TrainConfig

    config = vibr_params.replace(TrainConfig(), {"agent": {"lr": 1e-3}, "agent.tau": "0.01", "steps": 4.0})
    assert (config.agent.lr, config.agent.tau, config.steps) == (1e-3, 0.01, 4)
    assert vibr_params.to_mapping(config)["agent"]["lr"] == 1e-3
    assert "seed" not in vibr_params.to_mapping(config)["agent"]  # internal: train sets it from the run's seed
    with pytest.raises(ValueError, match="unknown parameter 'agent.lrr'"):
        vibr_params.replace(TrainConfig(), {"agent.lrr": 1})
    with pytest.raises(ValueError, match="'agent.hidden_dim': cannot read 2.5 as int"):
        vibr_params.replace(TrainConfig(), {"agent.hidden_dim": 2.5})
    with pytest.raises(ValueError, match=r"agent.tau=2.0: must be in \(0, 1\]"):
        vibr_params.replace(TrainConfig(), {"agent.tau": 2.0})


def test_ros_declares_every_field_with_its_description_and_takes_overrides(ros_env):
    import rclpy
    from rclpy.node import Node

    from vibr_learner.training.config import TrainConfig
    from vibr_sim.node import SimParameters

    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "-p", "agent.lr:=0.001", "-p", "agent.hidden_dim:=64",
                                      "-p", "agent.tau:=1", "-p", "rate_hz:=10.0", "-p", "cameras:=[1, 0]",
                                      "-p", "republish_period_s:=2"])
    try:
        node = Node("parameters_test", context=context)
        own = set(node.list_parameters([], 0).names)  # rclpy's (use_sim_time, ...)
        config = vibr_params.declare(node, TrainConfig(), int_as_float=True)
        sim = vibr_params.declare(node, SimParameters(), only=["rate_hz"], read_only=True)
        assert (config.agent.lr, config.agent.hidden_dim, config.steps, config.attach) == (1e-3, 64, None, [])
        assert config.agent.tau == 1.0 and isinstance(config.agent.tau, float)  # an integer for a float
        assert (sim.rate_hz, config.cameras) == (10.0, ["1", "0"])  # cameras by index or name: as text
        with pytest.raises(Exception, match="republish_period_s"):  # ROS's own typing: no integer for a double
            vibr_params.declare(node, SimParameters(), only=["republish_period_s"])
        declared = set(node.list_parameters([], 0).names) - own
        assert declared >= set(vibr_params.names(TrainConfig)) | {"rate_hz"}
        assert declared - set(vibr_params.names(TrainConfig)) <= {"rate_hz", "republish_period_s"}
        described = node.describe_parameter("agent.lr")
        assert described.description.startswith("Adam learning rate") and not described.read_only
        assert node.describe_parameter("rate_hz").read_only
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_what_a_node_holds_after_a_set_parameters_is_read_again(ros_env):
    """A managed node reads its parameters again at each configure: what ``held`` gives is what
    ``--ros-args`` gave, then what a ``set_parameters`` changed since (each of the declared type)."""
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from vibr_learner.serving.parameters import PolicyParameters

    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "-p", "policy:=a.pt", "-p", "image_timeout_s:=2.0"])
    try:
        node = Node("held_parameters_test", context=context)
        declared = vibr_params.declare(node, PolicyParameters())
        assert (declared.policy, declared.image_timeout_s, declared.safe_action) == ("a.pt", 2.0, [])
        results = node.set_parameters([Parameter("policy", value="b.pt"), Parameter("safe_action", value=[0.5])])
        assert all(r.successful for r in results), results
        now = vibr_params.held(node, PolicyParameters())
        assert (now.policy, now.image_timeout_s, now.safe_action) == ("b.pt", 2.0, [0.5])
        assert vibr_params.held(node, PolicyParameters(), only=["policy"]).image_timeout_s == 0.5  # only those
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_old_flat_agent_names_are_told_their_new_ones(tmp_path, capsys):
    from vibr_learner.training.config import load_yaml, parse_args

    old = tmp_path / "old.yaml"
    old.write_text("lr: 0.001\nhidden_dim: 64\nsteps: 10\n")
    with pytest.raises(ValueError, match=r"lr -> agent.lr, hidden_dim -> agent.hidden_dim.*agent: \{lr: \.\.\."):
        load_yaml(old)
    for flag in (["--algo", "drq"], ["--lr", "0.001"], ["--no-target-encoder"]):
        with pytest.raises(SystemExit):
            parse_args(flag)
        err = capsys.readouterr().err
        name = flag[0].removeprefix("--").removeprefix("no-").replace("-", "_")
        assert f"{name} -> agent.{name}" in err and f"--agent.{name.replace('_', '-')}" in err, err


def test_an_old_run_directory_resumes_with_its_flat_config_and_checkpoint(tmp_path):
    """A run written before the agent's parameters nested: its config.yaml is flat and its
    checkpoint's agent config has one learning rate per optimizer."""
    from vibr_learner.agent import VIBRSAC
    from vibr_learner.training.checkpoint import load_checkpoint, save_checkpoint
    from vibr_learner.training.config import from_mapping
    from vibr_learner.training.run_dir import RunDir
    from vibr_learner.training.loop import Trainer
    from vibr_sim.world import World

    values = dict(task="cartpole_swingup",
                  steps=40, initial_steps=20, updates_per_step=0.1, batch_size=4, replay_capacity=200, eval_every=0,
                  eval_episodes=1, checkpoint_every=20, eval_domains=[], final_eval_domains=[],
                  image_size=32, progress=False, device="cpu",
                  seed=3, agent={"algo": "drq", "hidden_dim": 16, "lr": 1e-3},
                  preset="paper")  # the scale of a run of before: the paper's (the cpu preset set none)
    config = from_mapping(values).resolve(False)
    run = RunDir(tmp_path / "run")
    with World("cartpole_swingup", ["C0", "C2"], image_size=32, seed=3) as world:
        Trainer(dataclasses.replace(config, steps=20), [world], run).train()
        run.save_config(config)
        run.close()
        # Rewrite both into the layout of before: flat names, actor/critic/alpha learning rates.
        flat = {**{k: v for k, v in config.to_dict().items() if k != "agent"},
                "algo": "drq", "hidden_dim": 16, "lr": 1e-3, "beta": -1.0, "tau": 5e-3}
        run.config_path.write_text(yaml.safe_dump(flat))
        path = run.checkpoint_path(run.checkpoint_steps()[0])
        state = load_checkpoint(path)
        for holder in (state["agent"]["config"], state["agent_config"]):
            lr = holder.pop("lr")
            holder.update(actor_lr=lr, critic_lr=lr, alpha_lr=lr)
        save_checkpoint(path, state)

        resumed_config = RunDir(tmp_path / "run").load_config()
        assert (resumed_config.agent.algo, resumed_config.agent.hidden_dim, resumed_config.agent.lr) == (
            "drq", 16, 1e-3)
        assert resumed_config == config
        resumed = Trainer(resumed_config, [world], RunDir(tmp_path / "run"))
        assert resumed.restore() == 20
        assert VIBRSAC.from_state_dict(load_checkpoint(path)["agent"]).config.lr == 1e-3
        assert resumed.train()["steps"] == 40

    state["agent"]["config"]["critic_lr"] = 3e-4
    with pytest.raises(ValueError, match="separate learning rates"):
        VIBRSAC.from_state_dict(state["agent"])


def test_the_learner_takes_nested_ros_parameters_and_refuses_old_flat_ones(ros_env):
    from tests.test_nodes_learner import configured  # the learner's configure on a real node

    config = configured(["--agent.tau", "0.01", "--ros-args", "--params-file", str(REPO / NODES[
        "vibr_learner.training.config:TrainConfig"]), "-p", "agent.lr:=0.001", "-p", "agent.algo:=drq"])
    # ROS parameters, the params file's nested agent: mapping among them, come after the flags.
    assert (config.agent.lr, config.agent.algo, config.agent.tau, config.agent.hidden_dim) == (1e-3, "drq", 5e-3, 512)
    assert configured(["--agent.tau", "0.01"]).agent.tau == 0.01
    with pytest.raises(ValueError, match="ROS parameters: .*lr -> agent.lr"):
        configured(["--ros-args", "-p", "lr:=0.001"])
    # The budget follows a task given as a ROS parameter, as it does a flag's (a launch file's task).
    assert configured(["--ros-args", "-p", "task:=cartpole_swingup"]).steps == 12_500
    assert configured(["--ros-args", "-p", "task:=cartpole_swingup", "-p", "steps:=40"]).steps == 40
    assert configured([]).steps == 50_000


def test_an_attached_learner_takes_the_simulators_task_and_its_budget():
    from types import SimpleNamespace

    from vibr_learner.nodes.learner import with_simulators_task
    from vibr_learner.training.config import TrainConfig

    sims = [SimpleNamespace(task="cartpole_swingup", name="/sim0/")]
    config = TrainConfig().resolve(cuda_available=False)
    taken = with_simulators_task(config, sims, {})
    assert (taken.task, taken.steps, taken.eval_every, taken.time_limit_s) == ("cartpole_swingup", 12_500, 2500, 0.0)
    given = with_simulators_task(dataclasses.replace(config, steps=77), sims, {"steps": 77}, ros_given={"eval_every"})
    assert (given.steps, given.eval_every, given.checkpoint_every) == (77, config.eval_every, 1250)
    with pytest.raises(ValueError, match="the simulators run cartpole_swingup"):
        with_simulators_task(config, sims, {"task": "finger_spin"})
