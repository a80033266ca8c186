"""An observer: one curriculum domain, split, camera and seed, with its own distraction state
(colours, camera pose, background video), rendering its view of the shared physics state.

Everything an observer changes in the model or data for its view (material colours, the
camera pose) is put back right after its render, so nothing leaks into the next view.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    agent_body: int = 1  # DCS centres moving cameras on the first body's subtree


class Observer:
    """One view: the spec's distractions, reset per episode from (observer seed, episode seed)."""

    def __init__(self, spec: ObserverSpec, scene: Scene) -> None:
        spec.validate()
        self.spec = spec
        self.domain: Domain = get_domain(spec.domain)
        self._scene = scene
        self.camera_id = resolve_camera(scene.model, spec.camera)
        self._fixed_camera = int(scene.model.cam_mode[self.camera_id]) == int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)
        self.videos: list[str] = []
        if self.domain.num_videos:
            self.videos = domain_videos(scene.backgrounds.videos(spec.split), self.domain)
            if not self.videos:
                raise BackgroundError(f"background source {scene.backgrounds.name} has no {spec.split} videos "
                                      f"for observer {spec.name}")
        self._original_rgb = scene.model.mat_rgba[:, :3].copy()
        self.colours: ColourWalk | None = None
        self.camera: CameraWalk | None = None
        self.background: VideoPlayback | None = None
        self.video: str | None = None

    @property
    def name(self) -> str:
        return self.spec.name

    def reset(self, episode_seed: int) -> None:
        """Draws this episode's distractions (the physics must be at the episode's start)."""
        colour_rng, camera_rng, video_rng = (np.random.Generator(np.random.PCG64(s)) for s in
                                             np.random.SeedSequence([self.spec.seed, episode_seed]).spawn(3))
        d, scene = self.domain, self._scene
        self.colours = ColourWalk(self._original_rgb, d.color_alpha, colour_rng) if d.color_alpha else None
        self.camera = None
        if d.camera_alpha:
            pos, mat, agent = self._task_camera()
            self.camera = CameraWalk(pos, mat, agent, self._fixed_camera, d.camera_alpha,
                                     scene.camera_upper_half, camera_rng)
        self.background = None
        if self.videos:
            self.video = self.videos[int(video_rng.integers(len(self.videos)))]
            r = scene.renderer
            width = skybox.face_size(r.height, float(scene.model.cam_fovy[self.camera_id]))
            self.background = VideoPlayback(scene.backgrounds.frames(self.video, skybox.FRAME_HEIGHT, width),
                                            video_rng)
        self._pose = self._advance_camera()

    def step(self) -> None:
        """Advances the distractions by one control step (after the physics has stepped)."""
        if self.colours is not None:
            self.colours.step()
        if self.background is not None:
            self.background.step()
        self._pose = self._advance_camera()

    def _task_camera(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        data = self._scene.data
        return (data.cam_xpos[self.camera_id].copy(), data.cam_xmat[self.camera_id].reshape(3, 3).copy(),
                data.subtree_com[self._scene.agent_body].copy())

    def _advance_camera(self) -> tuple[np.ndarray, np.ndarray] | None:
        return None if self.camera is None else self.camera.step(*self._task_camera())

    def render(self) -> np.ndarray:
        """This observer's view of the current physics state, ``H x W x 3 uint8``."""
        scene = self._scene
        model, data = scene.model, scene.data
        saved_rgba = saved_pos = saved_mat = None
        if self.colours is not None or self.background is not None:
            saved_rgba = model.mat_rgba.copy()
        if self.colours is not None:
            model.mat_rgba[:, :3] = self.colours.rgb
        if self.background is not None and scene.floor_material >= 0:
            model.mat_rgba[scene.floor_material, 3] = scene.floor_alpha  # DCS's translucent floor
        if self._pose is not None:
            saved_pos = data.cam_xpos[self.camera_id].copy()
            saved_mat = data.cam_xmat[self.camera_id].copy()
            data.cam_xpos[self.camera_id] = self._pose[0]
            data.cam_xmat[self.camera_id] = self._pose[1].reshape(-1)
        try:
            if self.background is None:
                image, _ = scene.renderer.render(data, self.camera_id)
                return image
            image, depth = scene.renderer.render(data, self.camera_id, skybox=False, with_depth=True)
            directions = scene.renderer.view_directions()
            sky, floor = scene.renderer.background_masks(depth, scene.floor_geoms, data, directions)
        finally:
            if saved_rgba is not None:
                model.mat_rgba[:] = saved_rgba
            if saved_pos is not None:
                data.cam_xpos[self.camera_id] = saved_pos
                data.cam_xmat[self.camera_id] = saved_mat
        _composite(image, skybox.sample(self.background.frame, directions), sky, floor, scene.floor_alpha)
        return image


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
