"""Multi-view replay: frame stacks across episode boundaries, wrap-around, storage size,
bad input and persistence."""

import os

import numpy as np
import pytest
import torch

from vibr_learner.observations.frames import FrameStack
from vibr_learner.training.replay import MultiViewReplay, ReplayError

H = W = 4


def views_of(frame_id: int, num_views: int = 2) -> np.ndarray:
    """Frame `frame_id` of every view: view v filled with frame_id + 100 * v (mod 256)."""
    return np.stack([np.full((H, W, 3), (frame_id + 100 * v) % 256, np.uint8) for v in range(num_views)])


def fill(buffer: MultiViewReplay, episode_lengths: list[int]) -> list[list[int]]:
    """Adds episodes whose frames carry consecutive ids; the action's first entry names the
    frame it leads to. Returns each episode's frame ids."""
    episodes, next_id = [], 0
    for length in episode_lengths:
        ids = list(range(next_id, next_id + length + 1))
        next_id += length + 1
        buffer.add(views_of(ids[0]), None, 0.0, 1.0, first=True)
        for i in ids[1:]:
            buffer.add(views_of(i), np.array([i, 0.0]), float(i), 0.0 if i == ids[-1] else 1.0, first=False)
        episodes.append(ids)
    return episodes


def expected_stack(ids: list[int], position: int, frames: int = 3) -> list[int]:
    """Frame ids of the stack ending at `position` of an episode, first frame repeated."""
    return [ids[max(0, position - back)] for back in range(frames - 1, -1, -1)]


def stack_ids(stack: torch.Tensor, view: int) -> list[int]:
    """Frame ids in one view's stack [3F, H, W]."""
    return [(int(v) - 100 * view) % 256 for v in stack[::3, 0, 0]]


def check_batch(batch: dict, episodes: list[list[int]]) -> None:
    where = {i: (ep, pos) for ep in episodes for pos, i in enumerate(ep)}
    for b in range(len(batch["action"])):
        frame = int(batch["action"][b, 0])
        ids, pos = where[frame]
        assert pos >= 1  # an episode's first frame is never a transition's next obs
        for view in range(2):
            assert stack_ids(batch["obs"][b, view], view) == expected_stack(ids, pos - 1)
            assert stack_ids(batch["next_obs"][b, view], view) == expected_stack(ids, pos)
        assert batch["reward"][b] == frame
        assert batch["discount"][b] == (0.0 if frame == ids[-1] else 1.0)


def test_frame_stacks_by_hand_across_an_episode_boundary():
    buffer = MultiViewReplay(100, 2, (H, W, 3), action_dim=2, frame_stack=3, seed=0)
    fill(buffer, [2, 4])  # frames 0,1,2 then 3,4,5,6,7
    assert len(buffer) == 6
    batch = buffer.sample(200)
    by_frame = {int(batch["action"][b, 0]): b for b in range(200)}
    assert set(by_frame) == {1, 2, 4, 5, 6, 7}
    # first transition of episode two: obs repeats its first frame, nothing of episode one
    b = by_frame[4]
    assert stack_ids(batch["obs"][b, 0], 0) == [3, 3, 3]
    assert stack_ids(batch["next_obs"][b, 0], 0) == [3, 3, 4]
    assert stack_ids(batch["obs"][b, 1], 1) == [3, 3, 3]
    b = by_frame[7]
    assert stack_ids(batch["obs"][b, 0], 0) == [4, 5, 6]
    assert stack_ids(batch["next_obs"][b, 1], 1) == [5, 6, 7]
    b = by_frame[2]
    assert stack_ids(batch["next_obs"][b, 0], 0) == [0, 1, 2]
    check_batch(batch, fill(MultiViewReplay(100, 2, (H, W, 3), 2), [2, 4]))


def test_transitions_and_batch_serve_every_held_transition_exactly_once():
    buffer = MultiViewReplay(100, 2, (H, W, 3), action_dim=2, frame_stack=3, seed=0)
    episodes = fill(buffer, [2, 4])
    index = buffer.transitions()
    assert len(index) == len(buffer) == 6
    batch = buffer.batch(index)
    assert [int(a) for a in batch["action"][:, 0]] == [1, 2, 4, 5, 6, 7]  # oldest first, starts left out
    check_batch(batch, episodes)
    with pytest.raises(ReplayError, match="transitions the replay holds"):
        buffer.batch(np.array([0]))  # an episode's first step: no transition
    with pytest.raises(ReplayError, match="transitions the replay holds"):
        buffer.batch(np.array([8]))  # not added yet
    with pytest.raises(ReplayError, match="non-empty"):
        buffer.batch(np.array([], np.int64))


def test_stacks_equal_what_frame_stack_gave_the_actor():
    buffer = MultiViewReplay(100, 2, (H, W, 3), action_dim=2, seed=1)
    (ids,) = fill(buffer, [5])
    stacker = FrameStack(3)
    acted = [stacker.reset(views_of(ids[0]))] + [stacker.push(views_of(i)) for i in ids[1:]]
    batch = buffer.sample(100)
    for b in range(100):
        pos = ids.index(int(batch["action"][b, 0]))
        assert np.array_equal(batch["obs"][b].numpy(), acted[pos - 1])
        assert np.array_equal(batch["next_obs"][b].numpy(), acted[pos])


def test_n_step_transitions_by_hand_stop_at_episode_ends_and_at_the_newest_step():
    buffer = MultiViewReplay(100, 2, (H, W, 3), action_dim=2, frame_stack=3, seed=4)
    fill(buffer, [2, 4])  # frames 0,1,2 then 3..7 (reward = frame id; discount 0 on 2 and 7)
    buffer.add(views_of(8), None, 0.0, 1.0, first=True)  # an episode still running
    buffer.add(views_of(9), np.array([9, 0.0]), 9.0, 1.0, first=False)
    batch = buffer.sample(300, n_step=3, gamma=0.5)
    by_frame = {int(batch["action"][b, 0]): b for b in range(300)}
    # frame the action leads to -> (n-step reward, discount, frame ids of next_obs' stack)
    expected = {
        1: (1 + 0.5 * 2, 0.0, [0, 1, 2]),          # cut by the episode's end after 2 steps
        4: (4 + 0.5 * 5 + 0.25 * 6, 0.25, [4, 5, 6]),  # a full 3-step transition
        5: (5 + 0.5 * 6 + 0.25 * 7, 0.0, [5, 6, 7]),
        7: (7.0, 0.0, [5, 6, 7]),
        9: (9.0, 1.0, [8, 8, 9]),                  # the newest step: nothing after it yet
    }
    for frame, (reward, discount, next_ids) in expected.items():
        b = by_frame[frame]
        assert batch["reward"][b].item() == pytest.approx(reward)
        assert batch["discount"][b].item() == pytest.approx(discount)
        for view in range(2):
            assert stack_ids(batch["next_obs"][b, view], view) == next_ids
    assert stack_ids(batch["obs"][by_frame[4], 0], 0) == [3, 3, 3]
    one_step = buffer.sample(300)  # n_step=1 is the plain transition
    b = [int(a) for a in one_step["action"][:, 0]].index(4)
    assert (one_step["reward"][b].item(), one_step["discount"][b].item()) == (4.0, 1.0)
    assert stack_ids(one_step["next_obs"][b, 0], 0) == [3, 3, 4]
    with pytest.raises(ReplayError, match="n_step"):
        buffer.sample(1, n_step=0)
    with pytest.raises(ReplayError, match="gamma"):
        buffer.sample(1, n_step=3)


def test_future_sequences_by_hand_stop_at_episode_ends_and_at_the_newest_step():
    buffer = MultiViewReplay(100, 2, (H, W, 3), action_dim=2, frame_stack=3, seed=5)
    episodes = fill(buffer, [2, 4])  # frames 0,1,2 then 3..7
    buffer.add(views_of(8), None, 0.0, 1.0, first=True)  # an episode still running
    buffer.add(views_of(9), np.array([9, 0.0]), 9.0, 1.0, first=False)
    episodes.append([8, 9])
    batch = buffer.sample(300, future=3)
    assert batch["future_obs"].shape == (300, 3, 2, 9, H, W) and batch["future_obs"].dtype == torch.uint8
    assert batch["future_action"].shape == (300, 3, 2) and batch["future_valid"].dtype == torch.bool
    assert torch.equal(batch["future_obs"][:, 0], batch["next_obs"])
    where = {i: (ep, pos) for ep in episodes for pos, i in enumerate(ep)}
    seen = set()
    for b in range(300):
        frame = int(batch["action"][b, 0])
        ids, pos = where[frame]
        seen.add(frame)
        valid = [pos + j < len(ids) for j in range(3)]  # o_{t+j+1} must be in the same episode
        assert batch["future_valid"][b].tolist() == valid
        for j in range(3):
            last = min(pos + j, len(ids) - 1)  # invalid steps repeat the last valid one
            assert int(batch["future_action"][b, j, 0]) == ids[last]
            for view in range(2):
                assert stack_ids(batch["future_obs"][b, j, view], view) == expected_stack(ids, last)
    assert seen == {1, 2, 4, 5, 6, 7, 9}
    by_index = buffer.batch(buffer.transitions(), future=2)
    assert by_index["future_valid"].tolist() == [[True, True], [True, False], [True, True], [True, True],
                                                 [True, True], [True, False], [True, False]]
    assert "future_obs" not in buffer.sample(4)
    with pytest.raises(ReplayError, match="future"):
        buffer.sample(1, future=-1)


def test_wrap_around_never_serves_overwritten_frames():
    buffer = MultiViewReplay(7, 2, (H, W, 3), action_dim=2, frame_stack=3, seed=2)
    episodes = fill(buffer, [3, 5, 4, 6, 2, 9])
    assert len(buffer) <= 7
    for _ in range(20):
        check_batch(buffer.sample(32), episodes)
    newest = {int(a) for a in buffer.sample(500)["action"][:, 0]}
    assert max(newest) == episodes[-1][-1]
    assert min(newest) >= episodes[-1][-1] - 6


def test_batch_layout_matches_the_agent_contract():
    buffer = MultiViewReplay(10, 2, (84, 84, 3), action_dim=3)
    buffer.add(np.zeros((2, 84, 84, 3), np.uint8), None, 0, 1, True)
    buffer.add(np.zeros((2, 84, 84, 3), np.uint8), np.zeros(3), 1, 1, False)
    batch = buffer.sample(4)
    assert batch["obs"].shape == batch["next_obs"].shape == (4, 2, 9, 84, 84)
    assert batch["obs"].dtype == torch.uint8
    assert batch["action"].shape == (4, 3) and batch["reward"].shape == batch["discount"].shape == (4,)


def test_bytes_per_transition_for_two_views_of_84x84_rgb():
    buffer = MultiViewReplay(action_dim=6)  # defaults: 100k transitions, K = 2, 84x84x3, stack 3
    assert buffer.capacity == 100_000
    assert buffer.bytes_per_transition <= 1.05 * 2 * 84 * 84 * 3


def test_bad_input_is_rejected_and_changes_nothing():
    buffer = MultiViewReplay(10, 2, (H, W, 3), action_dim=2)
    with pytest.raises(ReplayError, match="first=True"):
        buffer.add(views_of(0), np.zeros(2), 0, 1, first=False)
    fill(buffer, [2])
    with pytest.raises(ReplayError, match="views must be"):
        buffer.add(views_of(9, num_views=1), np.zeros(2), 0, 1, first=False)
    with pytest.raises(ReplayError, match="views must be"):
        buffer.add(views_of(9).astype(np.float32), np.zeros(2), 0, 1, first=False)
    with pytest.raises(ReplayError, match="action"):
        buffer.add(views_of(9), np.array([np.nan, 0]), 0, 1, first=False)
    with pytest.raises(ReplayError, match="finite"):
        buffer.add(views_of(9), np.zeros(2), float("inf"), 1, first=False)
    assert len(buffer) == 2
    assert {int(a) for a in buffer.sample(50)["action"][:, 0]} == {1, 2}
    with pytest.raises(ReplayError, match="without transitions"):
        MultiViewReplay(10, 2, (H, W, 3), action_dim=2).sample(1)


def test_save_and_load_resume_the_same_samples(tmp_path):
    buffer = MultiViewReplay(12, 2, (H, W, 3), action_dim=2, seed=3)
    episodes = fill(buffer, [4, 6, 5])
    buffer.sample(8)
    path = tmp_path / "replay.npz"
    buffer.save(path)
    assert os.listdir(tmp_path) == ["replay.npz"]  # no temporary file left behind
    loaded = MultiViewReplay.load(path)
    assert len(loaded) == len(buffer)
    for a, b in zip(buffer.sample(16).values(), loaded.sample(16).values()):
        assert torch.equal(a, b)
    # both keep going identically, across the wrap-around
    for target in (buffer, loaded):
        target.add(views_of(200), None, 0, 1, True)
        target.add(views_of(201), np.array([201, 0.0]), 201.0, 0.0, False)
    for a, b in zip(buffer.sample(16).values(), loaded.sample(16).values()):
        assert torch.equal(a, b)
    check_batch(loaded.sample(16), episodes + [[200, 201]])


def test_a_truncated_replay_file_names_the_file(tmp_path):
    buffer = MultiViewReplay(12, 2, (H, W, 3), action_dim=2)
    fill(buffer, [4])
    path = tmp_path / "replay.npz"
    buffer.save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ReplayError, match="replay.npz"):
        MultiViewReplay.load(path)
    with pytest.raises(ReplayError, match="missing.npz"):
        MultiViewReplay.load(tmp_path / "missing.npz")


def test_frame_stack_repeats_the_first_frame_and_keeps_the_oldest_first():
    stacker = FrameStack(3)
    first = stacker.reset(views_of(10))
    assert first.shape == (2, 9, H, W) and first.dtype == np.uint8
    assert stack_ids(torch.from_numpy(first[0]), 0) == [10, 10, 10]
    stacker.push(views_of(11))
    stacks = stacker.push(views_of(12))
    assert stack_ids(torch.from_numpy(stacks[1]), 1) == [10, 11, 12]
    assert stack_ids(torch.from_numpy(stacker.push(views_of(13))[0]), 0) == [11, 12, 13]
    with pytest.raises(ValueError, match="changed shape"):
        stacker.push(views_of(14, num_views=3))
    with pytest.raises(RuntimeError, match="before reset"):
        FrameStack(3).push(views_of(0))
