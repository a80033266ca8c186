"""Background sources (built-in offline set, DAVIS-style folder), video playback and the
curriculum's video sets."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from vibr_sim.backgrounds import DAVIS17_TRAIN, DAVIS17_VAL, BackgroundError, BuiltinSource, DavisFolder
from vibr_sim.curriculum import DOMAINS, domain_videos
from vibr_sim.distractions import VideoPlayback


@pytest.fixture(scope="module")
def builtin() -> BuiltinSource:
    return BuiltinSource()


def test_builtin_source_is_lazy() -> None:
    source = BuiltinSource()
    assert len(source.videos("train")) > 0
    assert not source._cache  # nothing read yet


def test_builtin_has_over_100_distinct_videos_in_disjoint_splits(builtin: BuiltinSource) -> None:
    train, evaluation = builtin.videos("train"), builtin.videos("eval")
    assert len(train) >= 50 and len(evaluation) >= 50 and len(train) + len(evaluation) >= 100
    assert not set(train) & set(evaluation)
    material = lambda v: v.rpartition("-")[0]  # noqa: E731
    assert not {material(v) for v in train} & {material(v) for v in evaluation}
    clips = {v: builtin.frames(v, 24, 24) for v in train + evaluation}
    for clip in clips.values():
        assert clip.ndim == 4 and clip.shape[1:] == (24, 24, 3) and clip.dtype == np.uint8
        assert len(clip) >= 30
        assert np.abs(np.diff(clip.astype(np.int16), axis=0)).mean() > 0.5  # it moves
    firsts = {v: c.mean(axis=0) for v, c in clips.items()}
    for a, b in itertools.combinations(firsts, 2):
        assert np.abs(firsts[a] - firsts[b]).mean() > 1.0, (a, b)


def test_builtin_frames_are_deterministic_and_read_only(builtin: BuiltinSource) -> None:
    video = builtin.videos("eval")[3]
    again = BuiltinSource().frames(video, 40, 30)
    clip = builtin.frames(video, 40, 30)
    np.testing.assert_array_equal(clip, again)
    assert clip.shape[1:3] == (40, 30)
    with pytest.raises(ValueError):
        clip[0, 0, 0, 0] = 1
    with pytest.raises(BackgroundError, match="unknown built-in background video"):
        builtin.frames("nonsense-0", 8, 8)


def test_domains_are_nested(builtin: BuiltinSource) -> None:
    for split in ("train", "eval"):
        videos = builtin.videos(split)
        sets = [domain_videos(videos, DOMAINS[d]) for d in ("C0", "C1", "C2", "C3", "C4")]
        assert [len(s) for s in sets] == [0, 2, 4, 8, 50]
        for small, large in zip(sets, sets[1:]):
            assert large[: len(small)] == small


def _write_video(root, name: str, frames: int, value: int) -> None:
    folder = root / name
    folder.mkdir(parents=True)
    for t in range(frames):
        image = np.full((48, 64, 3), value, np.uint8)
        image[:, :, 2] = t * 10  # frame number in red (OpenCV writes BGR)
        cv2.imwrite(str(folder / f"{t:05d}.jpg"), image)


def test_davis_folder_uses_the_official_lists(tmp_path) -> None:
    names = DAVIS17_TRAIN[:3] + DAVIS17_VAL[:2]
    for i, name in enumerate(names):
        _write_video(tmp_path, name, 4, 20 * i)
    source = DavisFolder(tmp_path)
    assert source.videos("train") == DAVIS17_TRAIN[:3]
    assert source.videos("eval") == DAVIS17_VAL[:2]
    clip = source.frames("bear", 21, 17)
    assert clip.shape == (4, 21, 17, 3)
    assert np.all(np.diff(clip[:, :, :, 0].mean(axis=(1, 2))) > 5)  # frames in file order


def test_davis_folder_with_other_names_splits_deterministically(tmp_path) -> None:
    for i in range(12):
        _write_video(tmp_path, f"clip{i:02d}", 2, i)
    (tmp_path / "not_a_video").mkdir()
    a, b = DavisFolder(tmp_path), DavisFolder(tmp_path)
    assert a.videos("train") == b.videos("train") and a.videos("eval") == b.videos("eval")
    assert sorted(a.videos("train") + a.videos("eval")) == [f"clip{i:02d}" for i in range(12)]
    assert not set(a.videos("train")) & set(a.videos("eval"))
    assert a.videos("eval") and a.videos("train")


def test_bad_background_folders_are_reported(tmp_path) -> None:
    with pytest.raises(BackgroundError, match="does not exist"):
        DavisFolder(tmp_path / "missing")
    with pytest.raises(BackgroundError, match="no video sub-folders"):
        DavisFolder(tmp_path)
    _write_video(tmp_path, "broken", 1, 0)
    (tmp_path / "broken" / "00001.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(BackgroundError, match="cannot read background frame .*00001.jpg"):
        DavisFolder(tmp_path).frames("broken", 8, 8)


def test_playback_goes_forward_then_backward() -> None:
    frames = np.arange(5)[:, None, None, None] * np.ones((5, 2, 2, 3), np.uint8)
    for seed in range(6):
        playback = VideoPlayback(frames, np.random.default_rng(seed))
        indices = [playback.index]
        for _ in range(20):
            playback.step()
            indices.append(playback.index)
            assert int(playback.frame[0, 0, 0]) == playback.index
        steps = np.diff(indices)
        assert set(steps.tolist()) <= {-1, 0, 1}
        # Direction changes only at the ends, where the index turns around.
        turns = [i for i in range(1, len(steps)) if steps[i] != steps[i - 1]]
        for i in turns:
            assert indices[i] in (0, 4)
        assert 0 in indices and 4 in indices
