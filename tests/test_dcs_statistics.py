"""The DCS distractions' step statistics, measured over many steps against the numbers of the
Distracting Control Suite (colour step std 0.03 alpha, camera speed at most 0.4 alpha r / 4,
roll speed at most pi/50 alpha, uniform initial draws) and the curriculum's alpha table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vibr_sim.curriculum import DOMAINS
from vibr_sim.distractions import CameraWalk, ColourWalk, cart_to_sphere

ORIGINAL = np.array([[0.2, 0.5, 0.8], [0.7, 0.3, 0.4], [0.5, 0.5, 0.5]])


def test_the_curriculum_is_the_papers_table():
    table = {name: (d.num_videos, d.color_alpha, d.camera_alpha) for name, d in DOMAINS.items()}
    assert table == {"C0": (0, 0.0, 0.0), "C1": (2, 0.1, 0.0), "C2": (4, 0.1, 0.1), "C3": (8, 0.2, 0.2),
                     "C4": (50, 0.3, 0.3)}


@pytest.mark.parametrize("alpha", [0.1, 0.3])
def test_colour_steps_have_std_three_hundredths_of_alpha_inside_the_box(alpha):
    walk = ColourWalk(ORIGINAL, alpha, np.random.default_rng(0))
    steps = []
    for _ in range(4000):
        before = walk.rgb.copy()
        after = walk.step().copy()
        inside = (before > walk.low + 1e-9) & (before < walk.high - 1e-9) & (after > walk.low + 1e-9) & (
            after < walk.high - 1e-9)
        steps.append((after - before)[inside])
    steps = np.concatenate(steps)
    assert len(steps) > 10_000
    assert np.std(steps) == pytest.approx(0.03 * alpha, rel=0.05)
    assert abs(np.mean(steps)) < 0.03 * alpha * 0.05


def test_colours_start_uniform_in_their_box():
    starts = np.array([ColourWalk(ORIGINAL, 0.2, np.random.default_rng(s)).rgb for s in range(3000)])
    low, high = np.clip(ORIGINAL - 0.2, 0, 1), np.clip(ORIGINAL + 0.2, 0, 1)
    unit = ((starts - low) / (high - low)).reshape(-1)
    assert unit.min() >= 0 and unit.max() <= 1
    assert unit.mean() == pytest.approx(0.5, abs=0.01)
    assert unit.var() == pytest.approx(1 / 12, rel=0.05)
    counts, _ = np.histogram(unit, bins=10, range=(0, 1))
    assert counts.min() > 0.8 * counts.mean()  # flat, not peaked at the original colour


@pytest.mark.parametrize("alpha", [0.1, 0.3])
@pytest.mark.parametrize("distance", [4.0, 8.0])  # cartpole's fixed camera, and one twice as far
def test_camera_speed_and_roll_speed_stay_within_dcs_limits(alpha, distance):
    """The speed limit scales with the start radius (r / 4): at r ~ 4 an unscaled limit would pass."""
    pos, mat = np.array([0.0, -distance, distance / 4]), np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    walk = CameraWalk(pos, mat, np.zeros(3), True, alpha, True, np.random.default_rng(1))
    radius = math.sqrt(pos @ pos)
    max_speed = 0.4 * alpha * radius / 4
    max_roll = math.pi / 50 * alpha
    positions, rolls = [], []
    for _ in range(3000):
        p, _ = walk.step(pos, mat, np.zeros(3))
        positions.append(p)
        rolls.append(walk.roll)
    positions, rolls = np.array(positions), np.array(rolls)
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert speeds.max() <= max_speed * (1 + 1e-6)
    assert speeds.max() > 0.8 * max_speed  # the limit is reached, not a much lower one
    assert np.abs(np.diff(rolls)).max() <= max_roll * (1 + 1e-6)
    assert np.abs(np.diff(rolls)).max() > 0.5 * max_roll
    for p, roll in zip(positions, rolls):
        assert walk.bounds.contains(*cart_to_sphere(p), roll)


def test_camera_starts_uniform_within_its_bounds():
    pos, mat = np.array([0.0, -4.0, 1.0]), np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    walks = [CameraWalk(pos, mat, np.zeros(3), True, 0.3, True, np.random.default_rng(s)) for s in range(2000)]
    b = walks[0].bounds
    for name, (low, high) in (("azimuth", b.azimuth), ("polar", b.polar), ("radius", b.radius), ("roll", b.roll)):
        unit = (np.array([getattr(w, name) for w in walks]) - low) / (high - low)
        assert unit.min() >= 0 and unit.max() <= 1, name
        assert unit.mean() == pytest.approx(0.5, abs=0.03), name
        assert unit.var() == pytest.approx(1 / 12, rel=0.1), name
