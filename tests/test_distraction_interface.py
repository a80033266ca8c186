"""The observers' distraction interface: a new distraction is one class in DISTRACTIONS and one
curriculum column; it leaves the other distractions' draws as they were, and what it changes
for its render is put back before the next view. The curriculum is kept by columns."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from vibr_sim import observers
from vibr_sim.curriculum import COLUMNS, DOMAIN_NAMES, DOMAINS, _domains
from vibr_sim.distractions import ColourWalk, VideoPlayback
from vibr_sim.observers import Distraction, RenderPass
from vibr_sim.world import World


class Dimming(Distraction):
    """A test distraction: every light dimmed by a factor drawn per episode and walked."""

    column = "camera_alpha"  # on in C2..C4

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self.factor = rng.uniform(0.3, 0.6)

    def step(self) -> None:
        self.factor = float(np.clip(self.factor + 0.01 * self._rng.standard_normal(), 0.3, 0.6))

    def apply(self, render: RenderPass) -> None:
        diffuse = self.scene.model.light_diffuse
        self._saved = diffuse.copy()
        diffuse *= self.factor

    def restore(self) -> None:
        self.scene.model.light_diffuse[:] = self._saved


def _states(world: World) -> list:
    out = []
    for o in world._observers:
        out.append((None if o.colours is None else o.colours.rgb.copy(),
                    None if o._pose is None else (o._pose[0].copy(), o._pose[1].copy()),
                    None if o.background is None else (o.video, o.background.index, o.background.direction)))
    return out


def _run(steps: int = 4) -> tuple[list, list, np.ndarray]:
    with World("cartpole_swingup", ["C2", "C0", "C1"], image_size=32, seed=4) as world:
        model = world._scene.model
        lights = model.light_diffuse.copy()
        rng = np.random.default_rng(0)
        frames, states = [world.reset().images], [_states(world)]
        for _ in range(steps):
            frames.append(world.step(rng.uniform(-1, 1, 1)).images)
            states.append(_states(world))
            np.testing.assert_array_equal(model.light_diffuse, lights)  # put back after the views
    return frames, states, lights


def test_a_new_distraction_is_one_class_and_leaves_the_others_as_they_were(monkeypatch) -> None:
    frames, states, _ = _run()
    monkeypatch.setattr(observers, "DISTRACTIONS", observers.DISTRACTIONS + (Dimming,))
    dimmed_frames, dimmed_states, _ = _run()
    for views, dimmed in zip(frames, dimmed_frames):
        assert np.abs(dimmed[0].astype(int) - views[0].astype(int)).mean() > 1.0  # the C2 view is dimmed
        np.testing.assert_array_equal(dimmed[1], views[1])  # C0 has no such column: as before
        np.testing.assert_array_equal(dimmed[2], views[2])  # nothing leaked into the next views
    for before, after in zip(states, dimmed_states):
        for (rgb, pose, video), (rgb2, pose2, video2) in zip(before, after):
            assert (rgb is None) == (rgb2 is None) and (pose is None) == (pose2 is None)
            if rgb is not None:
                np.testing.assert_array_equal(rgb, rgb2)
            if pose is not None:
                np.testing.assert_array_equal(pose[0], pose2[0])
                np.testing.assert_array_equal(pose[1], pose2[1])
            assert video == video2


def test_a_failing_render_still_puts_everything_back(monkeypatch) -> None:
    """restore runs for what was applied even when a later apply fails."""

    class Broken(Distraction):
        column = "num_videos"
        armed = False

        def reset(self, rng: np.random.Generator) -> None:
            pass

        def apply(self, render: RenderPass) -> None:
            if Broken.armed:
                raise RuntimeError("broken apply")

    monkeypatch.setattr(observers, "DISTRACTIONS", observers.DISTRACTIONS + (Broken,))
    with World("cartpole_swingup", ["C4"], image_size=16) as world:
        model, data = world._scene.model, world._scene.data
        rgba = model.mat_rgba.copy()
        Broken.armed = True
        with pytest.raises(RuntimeError, match="broken apply"):
            world.reset(seed=1)  # renders the first views
        np.testing.assert_array_equal(model.mat_rgba, rgba)
        cam_xpos, cam_xmat = data.cam_xpos.copy(), data.cam_xmat.copy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        np.testing.assert_array_equal(data.cam_xpos, cam_xpos)
        np.testing.assert_array_equal(data.cam_xmat, cam_xmat)


def test_the_same_seeds_draw_the_same_distractions() -> None:
    """Pinned draws of the colour and camera walks (cartpole's camera 0 is fixed, so its walk
    does not depend on the physics): a change of the seeding scheme shows here."""
    with World("cartpole_swingup", ["C4-train-cam0-seed7"], image_size=16, seed=0) as world:
        world.reset(seed=11)
        for _ in range(3):
            world.step([0.3])
        observer = world._observers[0]
        expected = [[0.8304649499274592, 0.699999988079071, 0.7187984675356007],
                    [0.8074750947968594, 0.7988486425191228, 0.5934237395920781]]
        np.testing.assert_allclose(observer.colours.rgb[:2], expected, rtol=1e-12)
        np.testing.assert_allclose(observer._pose[0], [-1.3733830697720402, -2.7788421455148753, 2.142202638866113],
                                   rtol=1e-12)


def test_each_distraction_draws_from_its_own_child_of_the_seed_pair() -> None:
    """Distraction kind i draws from the i-th child of (observer seed, episode seed), whichever
    others its domain has on (C1 has no camera walk: its video still draws from child 2)."""
    with World("cartpole_swingup", ["C1-train-cam0-seed3"], image_size=16) as world:
        world.reset(seed=5)
        observer = world._observers[0]
        children = np.random.SeedSequence([3, 5]).spawn(len(observers.DISTRACTIONS))
        rngs = {kind: np.random.Generator(np.random.PCG64(c)) for kind, c in zip(observers.DISTRACTIONS, children)}
        assert set(observer.distractions) == {observers.Colours, observers.Background}
        expected_rgb = ColourWalk(world._scene.model.mat_rgba[:, :3], DOMAINS["C1"].color_alpha,
                                  rngs[observers.Colours]).rgb
        np.testing.assert_array_equal(observer.colours.rgb, expected_rgb)
        rng = rngs[observers.Background]
        videos = observer.distractions[observers.Background].videos
        assert observer.video == videos[int(rng.integers(len(videos)))]
        playback = VideoPlayback(observer.background.frames, rng)
        assert (observer.background.index, observer.background.direction) == (playback.index, playback.direction)


def test_the_curriculum_columns_make_the_domains() -> None:
    assert list(DOMAINS) == list(DOMAIN_NAMES)
    for column, values in COLUMNS.items():
        assert [getattr(DOMAINS[n], column) for n in DOMAIN_NAMES] == list(values)
    with pytest.raises(ValueError, match="3 values for 5 domains"):
        _domains(DOMAIN_NAMES, {**COLUMNS, "color_alpha": (0.0, 0.1, 0.2)})
    with pytest.raises(ValueError, match="'blur' is not a Domain field"):
        _domains(DOMAIN_NAMES, {**COLUMNS, "blur": (0.0,) * 5})
