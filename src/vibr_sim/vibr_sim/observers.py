"""An observer: one curriculum domain, split, camera and seed, with its own distractions
(colours, camera pose, background video), rendering its view of the shared physics state.

Each distraction is one ``Distraction``: it draws its episode's state, steps it, changes the
model, data or render pass for its observer's render and puts back what it changed right
after, so nothing leaks into the next view. A new distraction is one such class, listed in
``DISTRACTIONS``, and one curriculum column that scales it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import cv2
import mujoco
import numpy as np

from . import skybox
from .backgrounds import BackgroundError, BackgroundSource
from .curriculum import Domain, check_split, domain_videos, get_domain
from .distractions import CameraWalk, ColourWalk, VideoPlayback
from .rendering import ViewRenderer


@dataclass(frozen=True)
class ObserverSpec:
    """Who looks: curriculum domain, video split, MuJoCo camera (index or name), seed."""

    domain: str = "C0"
    split: str = "train"
    camera: int | str = 0
    seed: int = 1

    @property
    def name(self) -> str:
        return f"{self.domain}-{self.split}-cam{self.camera}-seed{self.seed}"

    @classmethod
    def parse(cls, text: str, default_seed: int = 1) -> "ObserverSpec":
        """Parses ``"C2"``, or a name as ``name`` writes it (``"C2-eval-cam1-seed7"``); fields
        left out keep their defaults. Raises ValueError for an unknown domain or split."""
        parts = text.strip().split("-")
        fields: dict = {"domain": parts[0], "seed": default_seed}
        for part in parts[1:]:
            if part.startswith("seed") and part[4:].lstrip("-").isdigit():
                fields["seed"] = int(part[4:])
            elif part.startswith("cam") and part[3:]:
                fields["camera"] = int(part[3:]) if part[3:].isdigit() else part[3:]
            else:
                fields["split"] = part
        spec = cls(**fields)
        spec.validate()
        return spec

    def validate(self) -> None:
        get_domain(self.domain)
        check_split(self.split)


def resolve_camera(model: mujoco.MjModel, camera: int | str) -> int:
    """A camera index from an index or name; ValueError listing the model's cameras if unknown."""
    names = [model.camera(i).name for i in range(model.ncam)]
    if isinstance(camera, str) and camera.isdigit():
        camera = int(camera)
    if isinstance(camera, (int, np.integer)) and 0 <= camera < model.ncam:
        return int(camera)
    if isinstance(camera, str) and camera in names:
        return names.index(camera)
    choices = ", ".join(f"{i} ({n})" for i, n in enumerate(names))
    raise ValueError(f"unknown camera {camera!r}; valid cameras: {choices}")


@dataclass
class Scene:
    """What all observers of a world share: the model, the physics data, the renderer, the
    background source and the task's DCS constants."""

    model: mujoco.MjModel
    data: mujoco.MjData
    renderer: ViewRenderer
    backgrounds: BackgroundSource
    floor_geoms: list[int]
    floor_material: int   # the floor planes' material (DCS sets its alpha); -1: none
    floor_alpha: float
    camera_upper_half: bool
    agent_body: int = 1  # moving cameras centre on this body's subtree (DCS: the first body)


@dataclass
class RenderPass:
    """How one observer's view is rendered; a distraction's ``apply`` may change it."""

    skybox: bool = True        # draw the model's skybox
    with_depth: bool = False   # read the depth buffer too (given to ``overlay``)


class Distraction:
    """One distraction of one observer, scaled by the curriculum column ``column`` (the
    observer has it when its domain's value there is not 0).

    ``reset`` draws an episode's state from the distraction's own generator (the physics at
    the episode's start); ``step`` advances it one control step; ``apply`` changes the model,
    the data or the render pass for this observer's render and ``restore`` puts back what
    ``apply`` changed (it runs also when the render fails); ``overlay`` draws on the rendered
    image, before ``restore``. All but ``reset`` do nothing by default."""

    column: ClassVar[str]

    def __init__(self, scene: Scene, camera_id: int, spec: ObserverSpec) -> None:
        self.scene = scene
        self.camera_id = camera_id
        self.scale = getattr(get_domain(spec.domain), self.column)

    def reset(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def step(self) -> None:
        pass

    def apply(self, render: RenderPass) -> None:
        pass

    def restore(self) -> None:
        pass

    def overlay(self, image: np.ndarray, depth: np.ndarray | None) -> None:
        pass


class Colours(Distraction):
    """The materials' RGB on DCS's colour random walk."""

    column = "color_alpha"

    def __init__(self, scene: Scene, camera_id: int, spec: ObserverSpec) -> None:
        super().__init__(scene, camera_id, spec)
        self._original = scene.model.mat_rgba[:, :3].copy()
        self._saved: np.ndarray | None = None
        self.walk: ColourWalk | None = None

    def reset(self, rng: np.random.Generator) -> None:
        self.walk = ColourWalk(self._original, self.scale, rng)

    def step(self) -> None:
        self.walk.step()

    def apply(self, render: RenderPass) -> None:
        rgba = self.scene.model.mat_rgba
        self._saved = rgba[:, :3].copy()
        rgba[:, :3] = self.walk.rgb

    def restore(self) -> None:
        self.scene.model.mat_rgba[:, :3] = self._saved


def task_camera(scene: Scene, camera_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The task's own pose of a camera now (position, 3x3 frame) and the agent's centre."""
    data = scene.data
    return (data.cam_xpos[camera_id].copy(), data.cam_xmat[camera_id].reshape(3, 3).copy(),
            data.subtree_com[scene.agent_body].copy())


class CameraMotion(Distraction):
    """The camera on DCS's camera random walk. Its pose is made when it is needed (the render
    after the action repeat), from the task's camera pose of the last control step."""

    column = "camera_alpha"

    def __init__(self, scene: Scene, camera_id: int, spec: ObserverSpec) -> None:
        super().__init__(scene, camera_id, spec)
        model = scene.model
        # Still: a fixed camera of a body welded to the world (every DCS task's fixed camera is in
        # the worldbody). A rig's camera fixed to a moving link moves, so it walks as DCS's
        # tracking cameras do, around the agent's centre.
        self._fixed = (int(model.cam_mode[camera_id]) == int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)
                       and int(model.body_weldid[model.cam_bodyid[camera_id]]) == 0)
        self._saved: tuple[np.ndarray, np.ndarray] | None = None
        self._task_pose: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._pose: tuple[np.ndarray, np.ndarray] | None = None
        self.walk: CameraWalk | None = None

    def reset(self, rng: np.random.Generator) -> None:
        pos, mat, agent = task_camera(self.scene, self.camera_id)
        self.walk = CameraWalk(pos, mat, agent, self._fixed, self.scale, self.scene.camera_upper_half, rng)
        self._task_pose = None
        self.step()

    def step(self) -> None:
        self.walk.advance()
        if not self._fixed or self._task_pose is None:  # a fixed camera's pose ignores it
            self._task_pose = task_camera(self.scene, self.camera_id)
        self._pose = None

    @property
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the walk has put the camera: world position and 3x3 frame."""
        if self._pose is None:
            self._pose = self.walk.pose(*self._task_pose)
        return self._pose

    def apply(self, render: RenderPass) -> None:
        data, cam = self.scene.data, self.camera_id
        self._saved = data.cam_xpos[cam].copy(), data.cam_xmat[cam].copy()
        pos, mat = self.pose
        data.cam_xpos[cam] = pos
        data.cam_xmat[cam] = mat.reshape(-1)

    def restore(self) -> None:
        data, cam = self.scene.data, self.camera_id
        data.cam_xpos[cam], data.cam_xmat[cam] = self._saved


class Background(Distraction):
    """A background video on the skybox, seen through DCS's translucent floor: the view is
    rendered without the skybox and the frame composited along each background pixel's ray."""

    column = "num_videos"

    def __init__(self, scene: Scene, camera_id: int, spec: ObserverSpec) -> None:
        super().__init__(scene, camera_id, spec)
        self.videos = domain_videos(scene.backgrounds.videos(spec.split), get_domain(spec.domain))
        if not self.videos:
            raise BackgroundError(f"background source {scene.backgrounds.name} has no {spec.split} videos "
                                  f"for observer {spec.name}")
        self._saved_alpha: float | None = None
        self.video: str | None = None
        self.playback: VideoPlayback | None = None

    def reset(self, rng: np.random.Generator) -> None:
        scene = self.scene
        self.video = self.videos[int(rng.integers(len(self.videos)))]
        # Square, as DCS squashes every frame onto its 800 x 800 face: at the view's density
        # (what the GPU's mipmaps of that face give), never finer than the face itself.
        side = min(skybox.face_size(scene.renderer.height, float(scene.model.cam_fovy[self.camera_id])),
                   skybox.DCS_FACE)
        self.playback = VideoPlayback(scene.backgrounds.frames(self.video, side, side), rng)

    def step(self) -> None:
        self.playback.step()

    def apply(self, render: RenderPass) -> None:
        scene = self.scene
        if scene.floor_material >= 0:  # DCS's translucent floor
            self._saved_alpha = float(scene.model.mat_rgba[scene.floor_material, 3])
            scene.model.mat_rgba[scene.floor_material, 3] = scene.floor_alpha
        render.skybox = False
        render.with_depth = True

    def restore(self) -> None:
        scene = self.scene
        if self._saved_alpha is not None:
            scene.model.mat_rgba[scene.floor_material, 3] = self._saved_alpha
            self._saved_alpha = None

    def overlay(self, image: np.ndarray, depth: np.ndarray | None) -> None:
        scene = self.scene
        renderer = scene.renderer
        directions = renderer.view_directions()
        sky, floor = renderer.background_masks(depth, scene.floor_geoms, scene.data)
        _composite(image, skybox.sample(self.playback.frame, directions), sky, floor, scene.floor_alpha)


# Every distraction an observer may have, in the order their generators are spawned from the
# (observer seed, episode seed) pair: a new one goes last, so the others draw as before.
DISTRACTIONS: tuple[type[Distraction], ...] = (Colours, CameraMotion, Background)


class Observer:
    """One view: the spec's distractions, reset per episode from (observer seed, episode seed)."""

    def __init__(self, spec: ObserverSpec, scene: Scene) -> None:
        spec.validate()
        self.spec = spec
        self.domain: Domain = get_domain(spec.domain)
        self._scene = scene
        self.camera_id = resolve_camera(scene.model, spec.camera)
        self.distractions: dict[type[Distraction], Distraction] = {
            kind: kind(scene, self.camera_id, spec) for kind in DISTRACTIONS if getattr(self.domain, kind.column)}

    @property
    def name(self) -> str:
        return self.spec.name

    def reset(self, episode_seed: int) -> None:
        """Draws this episode's distractions (the physics must be at the episode's start)."""
        seeds = np.random.SeedSequence([self.spec.seed, episode_seed]).spawn(len(DISTRACTIONS))
        for kind, seed in zip(DISTRACTIONS, seeds):
            if kind in self.distractions:
                self.distractions[kind].reset(np.random.Generator(np.random.PCG64(seed)))

    def step(self) -> None:
        """Advances the distractions by one control step (after the physics has stepped)."""
        for distraction in self.distractions.values():
            distraction.step()

    def render(self) -> np.ndarray:
        """This observer's view of the current physics state, ``H x W x 3 uint8``."""
        scene = self._scene
        render = RenderPass()
        applied: list[Distraction] = []
        try:
            for distraction in self.distractions.values():
                distraction.apply(render)
                applied.append(distraction)
            image, depth = scene.renderer.render(scene.data, self.camera_id, skybox=render.skybox,
                                                 with_depth=render.with_depth)
            for distraction in applied:
                distraction.overlay(image, depth)
        finally:
            for distraction in reversed(applied):
                distraction.restore()
        return image

    # The distractions' states, for inspection (None where the domain has no such distraction).
    @property
    def colours(self) -> ColourWalk | None:
        d = self.distractions.get(Colours)
        return d.walk if d else None

    @property
    def camera(self) -> CameraWalk | None:
        d = self.distractions.get(CameraMotion)
        return d.walk if d else None

    @property
    def _pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        d = self.distractions.get(CameraMotion)
        return d.pose if d else None

    @property
    def background(self) -> VideoPlayback | None:
        d = self.distractions.get(Background)
        return d.playback if d else None

    @background.setter
    def background(self, playback: VideoPlayback) -> None:
        self.distractions[Background].playback = playback

    @property
    def video(self) -> str | None:
        d = self.distractions.get(Background)
        return d.video if d else None

    def _task_camera(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return task_camera(self._scene, self.camera_id)


def _composite(image: np.ndarray, background: np.ndarray, sky: np.ndarray, floor: np.ndarray,
               alpha: float) -> None:
    """In place: the skybox ``background`` where ``sky``; where ``floor``, the translucent floor
    (drawn over black) plus ``(1 - alpha)^2`` of it: what MuJoCo's blend of DCS's floor over
    the skybox gives (measured against DCS's texture upload: 0.49 of the sky shows through a
    floor of alpha 0.3, as if the plane were blended twice)."""
    if floor.any():
        through = cv2.addWeighted(background, (1.0 - alpha) ** 2, image, 1.0, 0.0)
        cv2.copyTo(through, floor.view(np.uint8), image)
    cv2.copyTo(background, sky.view(np.uint8), image)
