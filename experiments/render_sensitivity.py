"""How much a camera image changes when cartpole's pole tilts slightly, per render quality.

Balancing needs small pole angles and angular velocities read off 84x84 frames: at action
repeat 8, a pole turning at 0.3 rad/s moves about 1.4 degrees between frames. This renders the
pole upright and tilted by a few tenths of a degree to a few degrees (cart centred, the C0
observer) and prints the summed absolute pixel change against the upright image, for ``fast``
(no multisampling, shadows or reflections) and ``standard`` (DMC's own look) rendering.

    source ros_ws/env.bash
    MUJOCO_GL=egl python -m experiments.render_sensitivity
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from vibr_sim.rendering import QUALITIES
from vibr_sim.world import World

ANGLES_DEG = (0.25, 0.5, 1.0, 2.0, 5.0)


def pixel_change(quality: str, angles_deg: tuple[float, ...] = ANGLES_DEG, size: int = 84) -> dict[float, int]:
    """Summed |image(angle) - image(0)| over pixels and channels, per tilt in degrees."""
    with World("cartpole_swingup", ["C0"], size, quality=quality, seed=0) as world:
        world.reset(seed=0)

        def image(angle_deg: float) -> np.ndarray:
            return world.pose({"slider": 0.0, "hinge_1": np.deg2rad(angle_deg)}).images[0].astype(np.int64)

        upright = image(0.0)
        return {angle: int(np.abs(image(angle) - upright).sum()) for angle in angles_deg}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=84, help="image side in pixels")
    args = parser.parse_args(argv)
    changes = {quality: pixel_change(quality, size=args.size) for quality in QUALITIES}
    print("| tilt (deg) | " + " | ".join(f"{a:g}" for a in ANGLES_DEG) + " |")
    print("|---" * (len(ANGLES_DEG) + 1) + "|")
    for quality, change in changes.items():
        print(f"| {quality} | " + " | ".join(str(change[a]) for a in ANGLES_DEG) + " |")
    ratio = {a: changes["standard"][a] / max(changes["fast"][a], 1) for a in ANGLES_DEG}
    print("| standard / fast | " + " | ".join(f"{ratio[a]:.1f}" for a in ANGLES_DEG) + " |")
    as_json = {q: {str(a): v for a, v in c.items()} for q, c in changes.items()}
    print(json.dumps({"size": args.size, "pixel_change": as_json}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
