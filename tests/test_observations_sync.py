"""The ROS-free step synchronizer: joins, drops, duplicates, bounded memory."""

from __future__ import annotations

import itertools
import random

import numpy as np
import pytest

from vibr_interface import StepInfo
from vibr_learner.observations.sync import StepSynchronizer, SyncedStep

MS = 1_000_000


def info(step: int, episode: int = 0, reward: float = 0.5, last: bool = False) -> StepInfo:
    return StepInfo(episode_index=episode, step_index=step, reward=reward, discount=1.0,
                    first=step == 0, last=last, observer_names=("C0-train-cam0-seed1", "C2-train-cam0-seed2"))


def image(value: int) -> np.ndarray:
    return np.full((8, 8, 3), value % 256, np.uint8)


def parts(sync: StepSynchronizer, stamp: int, step: int, arrival: int):
    """The add calls of one full step, as thunks (so a test can order or omit them)."""
    calls = {f"camera_{k}": (lambda k=k: sync.add_image(k, stamp, image(10 * step + k), arrival_ns=arrival))
             for k in range(sync.num_views)}
    calls["joint_states"] = lambda: sync.add_joint_state(stamp, ["a", "b"], [step, -step], [1.0, 2.0],
                                                         arrival_ns=arrival)
    calls["step_info"] = lambda: sync.add_step_info(stamp, info(step), arrival_ns=arrival)
    return calls


@pytest.mark.parametrize("order", list(itertools.permutations(["camera_0", "camera_1", "joint_states", "step_info"])))
def test_any_arrival_order_completes_exactly_once(order):
    sync = StepSynchronizer(num_views=2, timeout_s=1.0, max_pending=8)
    calls = parts(sync, stamp=1234, step=7, arrival=0)
    results = [calls[name]() for name in order]
    assert results[:-1] == [None, None, None]
    step = results[-1]
    assert isinstance(step, SyncedStep)
    assert step.stamp_ns == 1234 and step.step_index == 7 and step.episode_index == 0
    assert step.reward == 0.5 and step.discount == 1.0 and not step.first and not step.last
    assert [int(img[0, 0, 0]) for img in step.images] == [70, 71]
    assert step.joint_names == ["a", "b"]
    np.testing.assert_array_equal(step.joint_positions, [7.0, -7.0])
    np.testing.assert_array_equal(step.joint_velocities, [1.0, 2.0])
    assert step.observer_names == ["C0-train-cam0-seed1", "C2-train-cam0-seed2"]
    assert sync.stats.completed == 1 and sync.stats.dropped == 0 and len(sync) == 0


def test_interleaved_steps_join_by_stamp():
    sync = StepSynchronizer(num_views=2, timeout_s=1.0, max_pending=16)
    all_calls = []
    for step in range(10):
        all_calls += list(parts(sync, stamp=1000 + step, step=step, arrival=step * MS).values())
    random.Random(3).shuffle(all_calls)
    done = [s for s in (c() for c in all_calls) if s is not None]
    assert sorted(s.step_index for s in done) == list(range(10))
    for s in done:
        assert s.stamp_ns == 1000 + s.step_index
        assert int(s.images[1][0, 0, 0]) == 10 * s.step_index + 1
    assert sync.stats.completed == 10 and len(sync) == 0


def test_incomplete_set_times_out_counted_per_missing_camera():
    sync = StepSynchronizer(num_views=2, timeout_s=0.5, max_pending=16)
    calls = parts(sync, stamp=5, step=0, arrival=0)
    for name in ("camera_0", "joint_states", "step_info"):
        calls[name]()
    assert sync.expire(400 * MS) == []  # not yet past the timeout
    dropped = sync.expire(600 * MS)
    assert [(d.stamp_ns, d.missing, d.reason) for d in dropped] == [(5, ("camera_1",), "timeout")]
    assert sync.stats.dropped_timeout == 1 and sync.stats.missing == {"camera_1": 1}
    assert len(sync) == 0
    # The straggler arriving after the drop does not start a new set.
    assert calls["camera_1"]() is None
    assert len(sync) == 0 and sync.stats.late == 1


def test_a_camera_that_stops_gives_one_drop_per_step_and_stays_bounded():
    sync = StepSynchronizer(num_views=2, timeout_s=0.05, max_pending=8)
    for step in range(200):
        calls = parts(sync, stamp=step, step=step, arrival=step * 10 * MS)  # 100 Hz
        for name, call in calls.items():
            if name != "camera_1":
                assert call() is None
        assert len(sync) <= 8
    sync.expire(10_000 * MS)
    assert sync.stats.completed == 0
    assert sync.stats.dropped == 200 and sync.stats.missing == {"camera_1": 200}
    assert len(sync) == 0


def test_flood_of_distinct_stamps_drops_oldest_and_bounds_memory():
    sync = StepSynchronizer(num_views=2, timeout_s=3600.0, max_pending=4)
    for stamp in range(1000):
        sync.add_image(0, stamp, image(1), arrival_ns=stamp)
        assert len(sync) <= 4
    assert sync.stats.dropped_overflow == 996
    # The newest four are still pending, and complete if their parts come.
    for stamp in range(996, 1000):
        calls = parts(sync, stamp=stamp, step=stamp, arrival=1000)
        calls["camera_1"]()
        calls["joint_states"]()
        assert isinstance(calls["step_info"](), SyncedStep)
    assert sync.stats.completed == 4
    assert sync.stats.missing == {"camera_1": 996, "joint_states": 996, "step_info": 996}
    # The memory of finished stamps is bounded too.
    assert len(sync._finished) <= sync._finished_capacity


def test_duplicates_keep_the_first_copy_and_repeats_after_completion_are_late():
    sync = StepSynchronizer(num_views=1, timeout_s=1.0, max_pending=4)
    assert sync.add_image(0, 9, image(1), arrival_ns=0) is None
    assert sync.add_image(0, 9, image(2), arrival_ns=0) is None
    assert sync.add_step_info(9, info(3), arrival_ns=0) is None
    assert sync.add_step_info(9, info(4), arrival_ns=0) is None
    step = sync.add_joint_state(9, ["j"], [0.0], [0.0], arrival_ns=0)
    assert int(step.images[0][0, 0, 0]) == 1 and step.step_index == 3
    assert sync.stats.duplicates == 2
    # The whole step again (a re-sent message): ignored, never completes twice.
    assert sync.add_image(0, 9, image(1), arrival_ns=1) is None
    assert sync.add_step_info(9, info(3), arrival_ns=1) is None
    assert sync.stats.late == 2 and sync.stats.completed == 1 and len(sync) == 0


def test_takes_the_real_step_info_message():
    from vibr_msgs.msg import StepInfo as StepInfoMsg

    msg = StepInfoMsg(episode_index=3, step_index=0, reward=0.0, discount=1.0, first=True, last=False,
                      task="cartpole_swingup", action_repeat=8, observer_names=["C0"])
    sync = StepSynchronizer(num_views=1, timeout_s=1.0, max_pending=4)
    sync.add_image(0, 77, image(5), arrival_ns=0)
    sync.add_joint_state(77, ["slider"], [0.1], [0.2], arrival_ns=0)
    step = sync.add_step_info(77, msg, arrival_ns=0)
    assert step.first and step.episode_index == 3 and step.observer_names == ["C0"]


def test_synced_step_has_every_world_step_field():
    """The learner treats a SyncedStep as a WorldStep (docs/architecture.md)."""
    from dataclasses import fields

    from vibr_sim.world import WorldStep

    assert {f.name for f in fields(WorldStep)} <= {f.name for f in fields(SyncedStep)}


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="num_views"):
        StepSynchronizer(num_views=0)
    with pytest.raises(ValueError, match="timeout_s"):
        StepSynchronizer(num_views=1, timeout_s=0)
    with pytest.raises(ValueError, match="max_pending"):
        StepSynchronizer(num_views=1, max_pending=0)
    sync = StepSynchronizer(num_views=2)
    with pytest.raises(ValueError, match="view 2"):
        sync.add_image(2, 0, image(0))
    assert len(sync) == 0


def test_older_incomplete_sets_are_abandoned_not_dropped_once_a_newer_step_is_taken():
    sync = StepSynchronizer(num_views=2, timeout_s=1.0, max_pending=8)
    copy = parts(sync, stamp=100, step=0, arrival=0)  # a re-published copy, one image lost
    for name in ("camera_0", "joint_states", "step_info"):
        copy[name]()
    newer = parts(sync, stamp=200, step=0, arrival=0)
    for name in ("camera_0", "camera_1", "joint_states", "step_info"):
        done = newer[name]()
    assert done is not None and len(sync) == 1
    assert sync.abandon_before(done.stamp_ns) == 1 and len(sync) == 0
    assert copy["camera_1"]() is None  # the lost part, come at last: late, no new set
    assert sync.expire(10**12) == []
    stats = sync.stats.as_dict()
    assert (stats["abandoned"], stats["dropped"], stats["late"], stats["completed"]) == (1, 0, 1, 1)
