"""Atomic checkpoints, clear errors for damaged files, and an exact resume."""

import json
import os
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from vibr_learner.agent import VIBRSAC, AgentConfig
from vibr_learner.training.checkpoint import (
    CheckpointError, atomic_write, capture_rng_state, load_checkpoint, restore_rng_state, save_checkpoint,
)
from vibr_learner.training.replay import MultiViewReplay


def test_round_trip_keeps_nested_state(tmp_path):
    state = {"weights": {"w": torch.arange(6.0).view(2, 3)}, "step": 7, "name": "walker", "list": [1.5, None]}
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, state)
    loaded = load_checkpoint(path)
    assert torch.equal(loaded["weights"]["w"], state["weights"]["w"])
    assert (loaded["step"], loaded["name"], loaded["list"]) == (7, "walker", [1.5, None])
    assert os.listdir(tmp_path) == ["ckpt.pt"]


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_a_damaged_checkpoint_names_the_file(tmp_path, damage):
    path = tmp_path / "agent_000100.pt"
    save_checkpoint(path, {"w": torch.randn(100)})
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) - 50]
    elif damage == "flip":
        data[-10] ^= 0xFF
    elif damage == "garbage":
        data = bytearray(b"not a checkpoint at all")
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="agent_000100.pt"):
        load_checkpoint(path)


def test_a_missing_checkpoint_names_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="nothing_here.pt"):
        load_checkpoint(tmp_path / "nothing_here.pt")


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"version": 1})
    with pytest.raises(RuntimeError, match="disk on fire"):
        with atomic_write(path) as f:
            f.write(b"half a new checkpoint")
            raise RuntimeError("disk on fire")
    assert load_checkpoint(path) == {"version": 1}
    assert os.listdir(tmp_path) == ["ckpt.pt"]


def test_rng_state_round_trip(tmp_path):
    random.seed(1)
    np.random.seed(2)
    torch.manual_seed(3)
    np.random.randn()  # leave a cached gaussian behind
    save_checkpoint(tmp_path / "rng.pt", capture_rng_state())
    expected = (random.random(), np.random.randn(3), torch.randn(3))
    restore_rng_state(load_checkpoint(tmp_path / "rng.pt"))
    assert random.random() == expected[0]
    assert np.array_equal(np.random.randn(3), expected[1])
    assert torch.equal(torch.randn(3), expected[2])


def assert_same_state(mine: Any, theirs: Any, where: str = "state") -> None:
    """Asserts that two nested states (mappings, sequences, tensors, arrays, plain values) are
    equal bit for bit, dtypes included; the message names the first entry that differs."""
    if isinstance(mine, Mapping):
        assert isinstance(theirs, Mapping) and set(mine) == set(theirs), \
            f"{where}: keys {sorted(map(str, mine))} != {sorted(map(str, theirs))}"
        for key in mine:
            assert_same_state(mine[key], theirs[key], f"{where}[{key!r}]")
    elif isinstance(mine, (list, tuple)):
        assert isinstance(theirs, (list, tuple)) and len(mine) == len(theirs), f"{where}: {mine!r} != {theirs!r}"
        for i, (a, b) in enumerate(zip(mine, theirs)):
            assert_same_state(a, b, f"{where}[{i}]")
    elif isinstance(mine, torch.Tensor):
        assert isinstance(theirs, torch.Tensor) and (mine.dtype, mine.shape) == (theirs.dtype, theirs.shape), \
            f"{where}: {mine.dtype} {tuple(mine.shape)} != {getattr(theirs, 'dtype', type(theirs))}"
        same = torch.equal(mine, theirs)
        assert same, f"{where} differs (max abs difference {(mine.double() - theirs.double()).abs().max().item():.3g})"
    elif isinstance(mine, np.ndarray):
        assert isinstance(theirs, np.ndarray) and mine.dtype == theirs.dtype, f"{where}: dtype differs"
        np.testing.assert_array_equal(mine, theirs, err_msg=where, strict=True)
    else:
        assert mine == theirs, f"{where}: {mine!r} != {theirs!r}"


def saved_replay(path: Path) -> dict[str, Any]:
    """A replay snapshot written by ``MultiViewReplay.save``: its arrays, and its metadata (the
    sampling generator's state among them) parsed."""
    with np.load(path, allow_pickle=False) as data:
        state = {key: data[key] for key in data.files}
    state["meta"] = json.loads(str(state["meta"]))
    return state


def filled_replay(seed: int) -> MultiViewReplay:
    rng = np.random.default_rng(seed)
    buffer = MultiViewReplay(64, 2, (32, 32, 3), action_dim=2, seed=seed)
    for step in range(40):
        first = step % 13 == 0
        buffer.add(rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8), rng.uniform(-1, 1, 2),
                   float(rng.random()), 1.0, first)
    return buffer


def train(agent: VIBRSAC, buffer: MultiViewReplay, updates: int) -> list[dict]:
    return [agent.update(buffer.sample(8)) for _ in range(updates)]


def test_resume_from_checkpoint_continues_with_the_same_losses(tmp_path):
    config = AgentConfig(hidden_dim=32, feature_dim=8, num_filters=8, seed=5)

    def fresh() -> tuple[VIBRSAC, MultiViewReplay]:
        torch.manual_seed(0)
        return VIBRSAC((9, 32, 32), 2, 2, config, "cpu"), filled_replay(7)

    agent, buffer = fresh()
    uninterrupted = train(agent, buffer, 6)
    agent_state = agent.state_dict()
    buffer.save(tmp_path / "uninterrupted.npz")

    agent, buffer = fresh()
    first_half = train(agent, buffer, 3)
    save_checkpoint(tmp_path / "ckpt.pt", {"agent": agent.state_dict(), "rng": capture_rng_state()})
    buffer.save(tmp_path / "replay.npz")
    del agent, buffer
    torch.manual_seed(123)  # disturb the global state; the checkpoint must restore what matters

    state = load_checkpoint(tmp_path / "ckpt.pt")
    restore_rng_state(state["rng"])
    resumed = VIBRSAC.from_state_dict(state["agent"], "cpu")
    assert resumed.update_count == 3 and resumed.config == config.for_task(None)  # beta < 0: the default's
    resumed_buffer = MultiViewReplay.load(tmp_path / "replay.npz")
    second_half = train(resumed, resumed_buffer, 3)
    assert first_half + second_half == uninterrupted
    # Not only the losses: every parameter, Adam moment, counter and generator, and the replay
    # with its sampling generator, are those of the uninterrupted run.
    assert_same_state(resumed.state_dict(), agent_state)
    resumed_buffer.save(tmp_path / "resumed.npz")
    assert_same_state(saved_replay(tmp_path / "resumed.npz"), saved_replay(tmp_path / "uninterrupted.npz"))
