"""The three dynamic distractions of the Distracting Control Suite, as state machines driven by
a numpy Generator: a colour random walk, a camera random walk on a sphere (around the world
origin for a fixed camera, around the agent for a moving one), and a background video played
forward then backward. Scales and update rules follow DCS (``suite_utils.py``, ``color.py``,
``camera.py``, ``background.py``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class ColourWalk:
    """Material RGB drawn within +-alpha of the original at reset, then a Gaussian random walk
    with step std 0.03 * alpha, clipped to that box (and to [0, 1])."""

    def __init__(self, original_rgb: np.ndarray, alpha: float, rng: np.random.Generator) -> None:
        self.low = np.clip(original_rgb - alpha, 0.0, 1.0)
        self.high = np.clip(original_rgb + alpha, 0.0, 1.0)
        self.step_std = 0.03 * alpha
        self._rng = rng
        self.rgb = self.low + rng.uniform(size=self.low.shape) * (self.high - self.low)

    def step(self) -> np.ndarray:
        rgb = self.rgb + self._rng.standard_normal(self.rgb.shape) * self.step_std
        self.rgb = np.minimum(np.maximum(rgb, self.low, out=rgb), self.high, out=rgb)  # np.clip, cheaper
        return self.rgb


def sphere_to_cart(radius: float, azimuth: float, polar: float) -> np.ndarray:
    """Cartesian point of spherical (radius, azimuth from +x, polar angle from +z)."""
    sin_polar = math.sin(polar)
    return np.array([radius * sin_polar * math.cos(azimuth), radius * sin_polar * math.sin(azimuth),
                     radius * math.cos(polar)])


def cart_to_sphere(point: np.ndarray) -> tuple[float, float, float]:
    """(radius, azimuth, polar) of a Cartesian point; the inverse of sphere_to_cart."""
    x, y, z = float(point[0]), float(point[1]), float(point[2])
    return math.sqrt(x * x + y * y + z * z), math.atan2(y, x), math.atan2(math.hypot(x, y), z)


def _axis_angle(axis: np.ndarray, cos: float, sin: float) -> np.ndarray:
    """Rodrigues' rotation about the unit vector ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return cos * np.eye(3) + sin * k + (1.0 - cos) * np.outer(axis, axis)


def look_at_upright(target: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """Camera frame (MuJoCo: looks along -z) at ``eye`` facing ``target`` with no roll: yaw then
    pitch, as DCS does when it keeps the camera in the upper half-space."""
    dx, dy, dz = (float(v) for v in target - eye)
    yaw = math.atan2(dx, dy)
    pitch = math.atan2(dz, math.hypot(dx, dy)) + math.pi / 2  # from looking at -z
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(-yaw), math.sin(-yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    return rz @ rx


def look_at_shortest(target: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """Camera frame at ``eye`` facing ``target`` by the shortest rotation from looking at -z
    (allows roll, but has no singularity above the target; DCS uses it for reacher)."""
    d = (target - eye) / np.linalg.norm(target - eye)
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(down, d)
    sin = float(np.linalg.norm(axis))
    return _axis_angle(axis / (sin + 1e-4), float(d @ down), sin)


def look_at_point(cam_pos: np.ndarray, cam_mat: np.ndarray, agent_pos: np.ndarray) -> np.ndarray:
    """The point a camera looks at: its agent distance away along its viewing axis."""
    distance = np.linalg.norm(cam_pos - agent_pos)
    return cam_pos + cam_mat @ np.array([0.0, 0.0, -distance])


@dataclass(frozen=True)
class CameraBounds:
    """Where the camera may go, in spherical coordinates around its centre."""

    radius: tuple[float, float]
    azimuth: tuple[float, float]
    polar: tuple[float, float]
    roll: tuple[float, float]

    def contains(self, radius: float, azimuth: float, polar: float, roll: float, tol: float = 1e-9) -> bool:
        return all(lo - tol <= v <= hi + tol for v, (lo, hi) in
                   ((radius, self.radius), (azimuth, self.azimuth), (polar, self.polar), (roll, self.roll)))


class CameraWalk:
    """DCS camera motion with scale alpha: the camera sits on a sphere around the world origin,
    looking at its initial look-at point (a fixed camera, as DCS), or around the agent's centre
    of mass, looking at its look-at point now (a moving camera); azimuth and polar angle within
    +-(pi/2) alpha of the start, roll within +-(pi/2) alpha, radius from 50% alpha closer to
    150% alpha farther. Velocity random walk (std 0.1 alpha, at most 0.4 alpha, scaled
    by radius / 4), roll velocity walk (std pi/300 alpha, at most pi/50 alpha). With
    ``upper_half`` the camera stays above the floor and looks without roll."""

    def __init__(self, cam_pos: np.ndarray, cam_mat: np.ndarray, agent_pos: np.ndarray, fixed: bool,
                 alpha: float, upper_half: bool, rng: np.random.Generator) -> None:
        self._rng = rng
        self.fixed = fixed
        self.upper_half = upper_half
        self._target = look_at_point(cam_pos, cam_mat, agent_pos)
        start = cam_pos if fixed else cam_pos - agent_pos
        r, azimuth, polar = cart_to_sphere(start)
        delta = np.pi / 2 * alpha
        az = (azimuth - delta, azimuth + delta)
        po = (polar - delta, polar + delta)
        if upper_half:
            # DCS: a centred camera has polar angle pi/2 and azimuth -pi/2. A limit that would
            # leave no room (a camera DCS never moves, e.g. one behind the agent) is not applied.
            po = _limit(po, 0.0, np.pi / 2)
            az = _limit(az, -np.pi, 0.0)
        self.bounds = CameraBounds(radius=(max(r - r * 0.5 * alpha, 0.0), r + r * 1.5 * alpha),
                                   azimuth=az, polar=po, roll=(-delta, delta))
        self._vel_scale = r / 4.0
        self._max_vel = 0.4 * alpha * self._vel_scale
        self._vel_std = 0.1 * alpha * self._vel_scale
        self._roll_std = np.pi / 300 * alpha
        self._max_roll_vel = np.pi / 50 * alpha
        b = self.bounds
        self.azimuth = rng.uniform(*b.azimuth)
        self.polar = rng.uniform(*b.polar)
        self.radius = rng.uniform(*b.radius)
        self.roll = rng.uniform(*b.roll)
        direction = rng.standard_normal(3)
        self._vel = direction / np.linalg.norm(direction) * rng.uniform(0.0, 0.4 * alpha)
        self._roll_vel = rng.uniform(-self._max_roll_vel, self._max_roll_vel)

    def step(self, cam_pos: np.ndarray, cam_mat: np.ndarray, agent_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advances the walk one control step; returns the camera's world position and 3x3
        frame. ``cam_pos``/``cam_mat`` are the task's own camera pose now (for a moving camera)."""
        self.advance()
        return self.pose(cam_pos, cam_mat, agent_pos)

    def advance(self) -> None:
        """Advances the walk one control step (its spherical coordinates and roll)."""
        self._vel = self._vel + self._rng.standard_normal(3) * self._vel_std
        self._roll_vel += float(self._rng.standard_normal()) * self._roll_std
        speed = math.sqrt(self._vel.dot(self._vel))  # np.linalg.norm, cheaper
        if speed > self._max_vel:
            self._vel *= self._max_vel / speed
        self._roll_vel = _clip(self._roll_vel, -self._max_roll_vel, self._max_roll_vel)
        b = self.bounds
        here = sphere_to_cart(self.radius, self.azimuth, self.polar)
        r, az, po = cart_to_sphere(here + self._vel)
        self.radius, self.azimuth, self.polar = _clip(r, *b.radius), _clip(az, *b.azimuth), _clip(po, *b.polar)
        self._there = sphere_to_cart(self.radius, self.azimuth, self.polar)
        self._vel = self._there - here
        roll = _clip(self.roll + self._roll_vel, *b.roll)
        self._roll_vel = roll - self.roll
        self.roll = roll

    def pose(self, cam_pos: np.ndarray, cam_mat: np.ndarray, agent_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The camera's world position and 3x3 frame where the walk is now, around the task's
        own camera pose ``cam_pos``/``cam_mat`` and ``agent_pos`` (for a moving camera; a
        fixed camera's pose does not depend on them)."""
        there = self._there
        look_at = look_at_upright if self.upper_half else look_at_shortest
        if self.fixed:
            pos, target = there, self._target
        else:
            pos, target = there + agent_pos, look_at_point(cam_pos, cam_mat, agent_pos)
        c, s = math.cos(self.roll), math.sin(self.roll)
        roll_mat = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return pos, look_at(target, pos) @ roll_mat


def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def _limit(interval: tuple[float, float], low: float, high: float) -> tuple[float, float]:
    limited = (max(interval[0], low), min(interval[1], high))
    return limited if limited[0] < limited[1] else interval


class VideoPlayback:
    """A background video played frame by frame from a random frame in a random direction,
    turning at its ends (forward then backward), as DCS plays its skybox videos."""

    def __init__(self, frames: np.ndarray, rng: np.random.Generator) -> None:
        self.frames = frames
        self.index = int(rng.integers(len(frames)))
        self.direction = int(rng.choice([-1, 1]))

    @property
    def frame(self) -> np.ndarray:
        return self.frames[self.index]

    def step(self) -> np.ndarray:
        self.index += self.direction
        if self.index <= 0:
            self.index, self.direction = 0, 1
        if self.index >= len(self.frames):
            self.index, self.direction = len(self.frames) - 1, -1
        return self.frame
