"""One dm_control task (DCS, suite or plug-in: ``vibr_sim.tasks``), one physics state, K
observers: each agent step advances the physics and the observers' distractions by the task's
action repeat (control steps) and renders all K views of that one state once (no ROS here)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import mujoco
import numpy as np

from .backgrounds import open_background_source
from .curriculum import check_split
from .observers import Observer, ObserverSpec, Scene
from .rendering import ViewRenderer, check_quality
from .cameras import CameraIntrinsics, intrinsics
from .tasks import camera_body_id, load_task


@dataclass
class WorldStep:
    """One agent step as dm_env gives it, with the K views of its state."""

    images: list[np.ndarray]          # K arrays H x W x 3 uint8 (rgb8, top row first)
    reward: float                     # summed over the action repeat; 0 on the first step
    discount: float                   # 0 at a terminal state, else 1
    first: bool
    last: bool
    episode_index: int                # episodes started since the world was made (0-based)
    step_index: int                   # agent steps since the episode's first step
    joint_names: list[str]
    joint_positions: np.ndarray       # rad or m (REP-103)
    joint_velocities: np.ndarray      # rad/s or m/s


class ActionError(ValueError):
    """An action the world refuses; ``kind`` is ``"length"`` or ``"nonfinite"``."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def parse_observers(observers: Sequence[ObserverSpec | str]) -> list[ObserverSpec]:
    """Specs from specs or strings; a string without a seed gets seed k+1 (k its position), so
    that repeating a domain (``["C2", "C2"]``) gives different observers."""
    if not observers:
        raise ValueError("a world needs at least one observer, e.g. ['C0', 'C2']")
    return [o if isinstance(o, ObserverSpec) else ObserverSpec.parse(o, default_seed=k + 1)
            for k, o in enumerate(observers)]


class World:
    """The simulator core: ``reset()`` and ``step(action)`` return a ``WorldStep``.

    Stepping after the last step of an episode starts the next one (its first step; the
    action is ignored), as dm_env does. Episode e without an explicit seed is seeded from
    (world seed, e), so a world made with the same arguments replays the same images.
    """

    def __init__(self, task: str, observers: Sequence[ObserverSpec | str], image_size: int | tuple[int, int] = 84,
                 quality: str = "fast", seed: int = 0, background_dir: str | None = None) -> None:
        self.task = task
        self.quality = check_quality(quality)
        specs = parse_observers(observers)
        height, width = (image_size, image_size) if isinstance(image_size, (int, np.integer)) else image_size
        if height < 1 or width < 1:
            raise ValueError(f"image size must be positive, got {image_size!r}")
        self.seed = int(seed)
        loaded = load_task(task)  # a DCS, suite or plug-in task, checked (TaskError says what is wrong)
        self.settings = loaded.settings
        self._env = loaded.environment
        physics = self._env.physics
        model: mujoco.MjModel = physics.model.ptr
        data: mujoco.MjData = physics.data.ptr
        self._backgrounds = open_background_source(background_dir)  # cheap: reads no frames yet
        vis = model.vis  # what a renderer sizes to the image, as the model had it (see _resize)
        self._model_buffers = (int(vis.global_.offwidth), int(vis.global_.offheight), int(vis.quality.shadowsize))
        self._renderer, self._scene = self._make_scene(model, data, int(height), int(width))
        try:
            self._observers = [Observer(s, self._scene) for s in specs]
        except Exception:
            self._renderer.close()
            raise
        spec = self._env.action_spec()
        self.action_low = np.asarray(spec.minimum, np.float64).copy()
        self.action_high = np.asarray(spec.maximum, np.float64).copy()
        self.action_dim = int(spec.shape[0])
        # The name of each action entry: a dm_control environment's action vector is the model's
        # actuators in order (empty when a task maps its actions otherwise).
        self.actuator_names = ([model.actuator(i).name or f"actuator_{i}" for i in range(model.nu)]
                               if model.nu == self.action_dim else [])
        self.action_repeat = self.settings.action_repeat
        self.control_timestep = float(self._env.control_timestep())  # seconds per physics control step
        # Simulated seconds per agent step: what a policy trained here expects between its frames.
        self.control_period_s = self.action_repeat * self.control_timestep
        self.image_size = (int(height), int(width))
        joints = [j for j in range(model.njnt)
                  if int(model.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))]
        self.joint_names = [model.joint(j).name for j in joints]
        self._qpos_index = np.array([model.jnt_qposadr[j] for j in joints], int)
        self._qvel_index = np.array([model.jnt_dofadr[j] for j in joints], int)
        self._episode_index = -1
        self._step_index = 0
        self._last = True

    def _make_scene(self, model: mujoco.MjModel, data: mujoco.MjData, height: int,
                    width: int) -> tuple[ViewRenderer, Scene]:
        grid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "grid")
        floors = [g for g in range(model.ngeom)
                  if model.geom_matid[g] == grid and int(model.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_PLANE)]
        renderer = ViewRenderer(model, height, width, self.quality)
        return renderer, Scene(model, data, renderer, self._backgrounds, floors, grid if floors else -1,
                               self.settings.floor_alpha, self.settings.camera_upper_half,
                               camera_body_id(model, self.settings))

    @property
    def observer_names(self) -> list[str]:
        return [o.name for o in self._observers]

    @property
    def observers(self) -> list[ObserverSpec]:
        return [o.spec for o in self._observers]

    @property
    def camera_intrinsics(self) -> list[CameraIntrinsics]:
        """Each view's pinhole intrinsics, as its camera_info carries them (from its camera's fovy
        and the image size; the camera walk moves a camera, it does not zoom its lens)."""
        model = self._scene.model
        height, width = self.image_size
        return [intrinsics(float(model.cam_fovy[o.camera_id]), width, height) for o in self._observers]

    @property
    def camera_names(self) -> list[str]:
        """The model's name of each view's camera (its index as text when it has none)."""
        model = self._scene.model
        return [model.camera(o.camera_id).name or str(o.camera_id) for o in self._observers]

    @property
    def num_views(self) -> int:
        return len(self._observers)

    @property
    def episode_index(self) -> int:
        return self._episode_index

    def reset(self, seed: int | None = None, domains: Sequence[str] | None = None,
              split: str | None = None, image_size: int | None = None) -> WorldStep:
        """Starts a new episode. ``domains`` (one per observer) and ``split`` replace the
        observers' own for this and later episodes, and so does ``image_size`` (square, pixels)
        the size of the images: a learner asks a simulator it did not start for its own size,
        and gets the pixels of a world made at that size; ``seed`` fixes this episode's
        randomness."""
        if image_size is not None and (image_size, image_size) != self.image_size:
            self._resize(int(image_size))
        if domains is not None or split is not None:
            self._reconfigure(domains, split)
        self._episode_index += 1
        if seed is None:
            seed = int(np.random.SeedSequence([self.seed, self._episode_index]).generate_state(1)[0])
        self._env.task.random.seed(int(seed) % 2**32)
        self._env.reset()
        for observer in self._observers:
            observer.reset(int(seed))
        self._step_index = 0
        self._last = False
        return self._make_step(reward=0.0, discount=1.0, first=True, last=False)

    def _resize(self, side: int) -> None:
        """A new renderer at ``side`` x ``side`` and the observers again on it (their state is
        drawn at each reset, so the next episode is what a world of that size renders)."""
        if side < 1:
            raise ValueError(f"image size must be positive, got {side}")
        model, data = self._scene.model, self._scene.data
        vis = model.vis
        vis.global_.offwidth, vis.global_.offheight, vis.quality.shadowsize = self._model_buffers
        renderer, scene = self._make_scene(model, data, side, side)
        try:
            observers = [Observer(o.spec, scene) for o in self._observers]
        except Exception:
            renderer.close()
            raise
        self._renderer.close()
        self._renderer, self._scene, self._observers = renderer, scene, observers
        self.image_size = (side, side)

    def _reconfigure(self, domains: Sequence[str] | None, split: str | None) -> None:
        current = self.observers
        if domains is not None and len(domains) not in (0, len(current)):
            raise ValueError(f"got {len(domains)} domains for {len(current)} observers")
        if split:
            check_split(split)
        specs = [ObserverSpec(d if domains else s.domain, split or s.split, s.camera, s.seed)
                 for s, d in zip(current, domains or [None] * len(current))]
        self._observers = [Observer(s, self._scene) for s in specs]  # validates before replacing

    def check_action(self, action: Sequence[float] | np.ndarray) -> np.ndarray:
        """The action as float64 clipped to the bounds; ActionError for a wrong length or a
        NaN/inf entry."""
        a = np.asarray(action, np.float64).reshape(-1)
        if a.shape[0] != self.action_dim:
            raise ActionError("length", f"action has {a.shape[0]} entries, {self.task} takes {self.action_dim}")
        if not np.all(np.isfinite(a)):
            raise ActionError("nonfinite", f"action has NaN or inf entries: {a.tolist()}")
        return np.clip(a, self.action_low, self.action_high)

    def step(self, action: Sequence[float] | np.ndarray) -> WorldStep:
        """Applies the (clipped) action for the task's action repeat and renders the K views."""
        if self._last:
            return self.reset()
        a = self.check_action(action)
        reward, discount, last = 0.0, 1.0, False
        for _ in range(self.action_repeat):
            step_reward, step_discount = self._control_step(a)
            reward += float(step_reward or 0.0)
            # DCS's wrappers move colours, camera and video on every control step; under an
            # action repeat the views are rendered once, at its end.
            for observer in self._observers:
                observer.step()
            if step_discount is not None:
                last, discount = True, float(step_discount)
                break
        self._step_index += 1
        self._last = last
        return self._make_step(reward=reward, discount=discount if last else 1.0, first=False, last=last)

    def _control_step(self, action: np.ndarray) -> tuple[float | None, float | None]:
        """One control step as dm_control's ``Environment.step`` takes it, without building the
        observation (nothing here reads it: the views are the observation; it costs as much as
        the physics step): the reward, and the discount at the episode's end, else None."""
        env = self._env
        task, physics = env.task, env.physics
        task.before_step(action, physics)
        physics.step(env._n_sub_steps)
        task.after_step(physics)
        reward = task.get_reward(physics)
        env._step_count += 1
        discount = 1.0 if env._step_count >= env._step_limit else task.get_termination(physics)
        if discount is not None:
            env._reset_next_step = True
        return reward, discount

    def pose(self, joint_positions: Mapping[str, float]) -> WorldStep:
        """Puts the named joints at these positions (m or rad; the rest stay), every joint at
        rest, and renders the K views there: a probe of what the cameras resolve. The
        episode goes on from this state; its step index and reward do not move."""
        if self._episode_index < 0:
            raise RuntimeError("pose() needs an episode: call reset() first")
        unknown = sorted(set(joint_positions) - set(self.joint_names))
        if unknown:
            raise ValueError(f"unknown joints {unknown}; {self.task} has {self.joint_names}")
        data = self._scene.data
        for name, value in joint_positions.items():
            data.qpos[self._qpos_index[self.joint_names.index(name)]] = float(value)
        data.qvel[:] = 0.0
        self._env.physics.forward()
        return self._make_step(reward=0.0, discount=1.0, first=False, last=False)

    def _make_step(self, reward: float, discount: float, first: bool, last: bool) -> WorldStep:
        self._renderer.make_current()
        images = [o.render() for o in self._observers]
        data = self._scene.data
        return WorldStep(images=images, reward=reward, discount=discount, first=first, last=last,
                         episode_index=self._episode_index, step_index=self._step_index,
                         joint_names=list(self.joint_names), joint_positions=data.qpos[self._qpos_index].copy(),
                         joint_velocities=data.qvel[self._qvel_index].copy())

    def close(self) -> None:
        """Frees the renderer (idempotent)."""
        self._renderer.close()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
