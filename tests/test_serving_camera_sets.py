"""The approximate-time join of free-running cameras and their dropping out, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from vibr_learner.serving.camera_sets import LIVE, SILENT, STALLED, WAITING, ApproximateTimeJoiner

MS = 1_000_000


def frame(value: int) -> np.ndarray:
    return np.full((4, 4, 3), value, dtype=np.uint8)


class Rig:
    """Cameras at their own rates, stamp offsets and jitter, on a simulated clock."""

    def __init__(self, joiner: ApproximateTimeJoiner, rates_hz, offsets_ms, jitter_ms=3.0, seed=0):
        self.joiner, self.rates, self.offsets = joiner, rates_hz, offsets_ms
        self.rng = np.random.default_rng(seed)
        self.jitter = jitter_ms
        self.next_s = [0.0] * len(rates_hz)
        self.alive = [True] * len(rates_hz)
        self.now = 0.0
        self.sets = []

    def run(self, seconds: float, tick_s: float = 0.005) -> None:
        end = self.now + seconds
        while self.now < end:
            self.now += tick_s
            for v, rate in enumerate(self.rates):
                if self.alive[v] and self.now >= self.next_s[v]:
                    stamp = self.now + (self.offsets[v] + self.rng.uniform(-self.jitter, self.jitter)) / 1e3
                    self.joiner.add_frame(v, round(stamp * 1e9), frame(v), self.now)
                    self.next_s[v] = self.now + 1.0 / rate
            got = self.joiner.newest_set(self.now)
            if got is not None:
                self.sets.append((self.now, got))


def test_cameras_stamped_apart_make_sets_within_the_skew():
    joiner = ApproximateTimeJoiner(3, max_skew_s=0.04, image_timeout_s=0.5)
    rig = Rig(joiner, [30, 30, 15], [0, 4, -7])
    rig.run(3.0)
    assert len(rig.sets) > 30  # the exact-stamp join makes none of these
    for _, s in rig.sets:
        assert s.views == (0, 1, 2) and s.skew_ns <= 40 * MS
        assert [int(f[0, 0, 0]) for f in s.frames] == [0, 1, 2]
    stamps = [s.stamp_ns for _, s in rig.sets]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # each set newer than the last


def test_a_set_is_the_newest_one_frame_per_camera():
    joiner = ApproximateTimeJoiner(2, max_skew_s=0.010, image_timeout_s=1.0)
    joiner.add_frame(0, 100 * MS, frame(1), 0.10)
    assert joiner.newest_set(0.10).views == (0,)  # camera 1 has sent nothing yet: not in the set
    assert [r.state for r in joiner.reports(0.10)] == [LIVE, WAITING]
    joiner.add_frame(1, 98 * MS, frame(2), 0.101)
    assert joiner.newest_set(0.101) is None  # its newest frame is the one handed out already
    joiner.add_frame(0, 133 * MS, frame(3), 0.133)
    joiner.add_frame(0, 166 * MS, frame(4), 0.166)
    joiner.add_frame(1, 131 * MS, frame(5), 0.167)  # camera 1 lags a frame behind
    s = joiner.newest_set(0.167)
    assert s.stamps_ns == (133 * MS, 131 * MS) and s.frames[:, 0, 0, 0].tolist() == [3, 5]
    assert s.skew_ns == 2 * MS and s.stamp_ns == 133 * MS
    assert joiner.newest_set(0.168) is None  # nothing newer
    joiner.add_frame(1, 180 * MS, frame(6), 0.18)  # 14 ms from camera 0's newest: beyond the skew
    assert joiner.newest_set(0.18) is None
    joiner.add_frame(0, 199 * MS, frame(7), 0.199)
    assert joiner.newest_set(0.199) is None  # 19 ms apart: still beyond it


def test_a_camera_that_stops_leaves_the_set_and_comes_back():
    joiner = ApproximateTimeJoiner(3, max_skew_s=0.04, image_timeout_s=0.3)
    rig = Rig(joiner, [30, 30, 15], [0, 4, -7])
    rig.run(1.0)
    rig.alive[1] = False
    killed_at = rig.now
    rig.run(1.0)
    during = [(t, s) for t, s in rig.sets if t > killed_at]
    gaps = np.diff([killed_at] + [t for t, _ in during])
    assert gaps.max() <= 0.1  # the others go on once its next frame is overdue (1.5 x 33 ms + the skew)
    assert during[-1][1].views == (0, 2)
    assert [c for c in joiner.changes(rig.now) if c[0] == 1][-1] == (1, LIVE, SILENT)
    rig.alive[1] = True
    back_at = rig.now
    rig.run(0.5)
    assert any(s.views == (0, 1, 2) for t, s in rig.sets if t > back_at)
    assert joiner.reports(rig.now)[1].state == LIVE


def test_fewer_live_cameras_than_min_cameras_make_no_set():
    joiner = ApproximateTimeJoiner(2, max_skew_s=0.04, image_timeout_s=0.3, min_cameras=2)
    rig = Rig(joiner, [30, 30], [0, 3])
    rig.run(0.5)
    assert rig.sets
    rig.alive[0] = False
    count = len(rig.sets)
    rig.run(1.0)
    assert len(rig.sets) <= count + 1  # at most one more, before camera 0 was overdue
    assert [r.state for r in joiner.reports(rig.now)] == [SILENT, LIVE]


def test_a_camera_repeating_its_last_stamp_is_stalled():
    joiner = ApproximateTimeJoiner(2, max_skew_s=0.04, image_timeout_s=0.2)
    now = 0.0
    for i in range(30):
        now = i * 0.033
        joiner.add_frame(0, round(now * 1e9), frame(0), now)
        joiner.add_frame(1, 0 if i > 5 else round(now * 1e9), frame(1), now)  # frozen after frame 5
        joiner.newest_set(now)
    states = [r.state for r in joiner.reports(now)]
    assert states == [LIVE, STALLED]
    assert joiner.newest_set(now + 0.001) is None or joiner.newest_set(now + 0.001).views == (0,)


def test_reports_rate_and_skew():
    joiner = ApproximateTimeJoiner(2, max_skew_s=0.04, image_timeout_s=0.5)
    assert [r.state for r in joiner.reports(0.0)] == [WAITING, WAITING]
    rig = Rig(joiner, [30, 15], [0, -7], jitter_ms=0.0)
    rig.run(2.0)
    reports = joiner.reports(rig.now)
    assert reports[0].rate_hz == pytest.approx(30, rel=0.15) and reports[1].rate_hz == pytest.approx(15, rel=0.15)
    assert all(abs(r.skew_ms) <= 40 for r in reports)


def test_bad_arguments():
    with pytest.raises(ValueError, match="min_cameras"):
        ApproximateTimeJoiner(2, 0.04, 0.5, min_cameras=3)
    with pytest.raises(ValueError, match="max_skew_s"):
        ApproximateTimeJoiner(2, 0.0, 0.5)
    with pytest.raises(ValueError, match="view 2"):
        ApproximateTimeJoiner(2, 0.04, 0.5).add_frame(2, 0, frame(0), 0.0)
