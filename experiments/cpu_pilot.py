"""The CPU-scale pilot's figure: each candidate's C0 learning curve (cartpole_swingup, seed 0).

Reads only committed files (each candidate's ``eval.csv``: ``docs/results/cpu_pilot/`` and the
runs it refers to) and writes ``docs/results/cpu_pilot/c0_curves.png``; the table is in
``docs/results.md``, "A CPU scale for cartpole_swingup" (notes: ``docs/results/cpu_pilot/notes.md``).

    source ros_ws/env.bash && python -m experiments.cpu_pilot
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from vibr_learner.evaluation.scores import plot_sample_efficiency

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
PILOT = RESULTS / "cpu_pilot"
# label -> eval.csv (steps of 8 frames; returns of 5 episodes per evaluation, 10 at the end).
CANDIDATES = {
    "A: b64, 1 upd/step, h512, 3-step": RESULTS / "paper_grid/cpu/cartpole_swingup/runs/vibr-seed0"
                                                  / "eval.csv",
    "E vibr: b64, 2 upd/step, h1024, clip": PILOT / "E-vibr-seed0-eval.csv",
    "E erm": PILOT / "E-erm-seed0-eval.csv",
    "F vibr: b128, 2 upd/step, h1024, clip": PILOT / "F-vibr-seed0-eval.csv",
    "H: E with K = 1 (C0 only)": PILOT / "H-vibr-k1-seed0-eval.csv",
    "J: E with tau 0.025": PILOT / "J-vibr-tau0.025-seed0-eval.csv",
    "I: E at 84 px": PILOT / "I-vibr-84px-seed0-eval.csv",
    "K: H with 32 filters": PILOT / "K-vibr-k1-32filters-seed0-eval.csv",
    "M: E with lr 3e-4": PILOT / "M-vibr-lr3e-4-seed0-eval.csv",
    "N: E at 84 px, 32 filters": PILOT / "N-vibr-84px-32filters-seed0-eval.csv",
    "O: K at run 8's commit": PILOT / "O-vibr-k1-32filters-7cc22fa-seed0-eval.csv",
    "P: K at batch 128": PILOT / "P-vibr-k1-32filters-b128-seed0-eval.csv",
    "R: P at K = 2 (C0 + C2)": PILOT / "R-vibr-32filters-b128-seed0-eval.csv",
    "run 8 vibr (84 px, 32 filters, b128)": RESULTS / "cartpole_swingup/vibr-seed0-eval.csv",
    "run 8 beta 0": RESULTS / "cartpole_swingup/drq-seed0-eval.csv",
}


# The same agent and settings as E from cartpole's state instead of pixels (experiments.state_control's output).
STATE_CONTROL = {"E's agent from the state (no pixels)": PILOT / "state-control-seed0.log"}


def c0_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(frames [P], mean C0 return / 1000 [1, 1, P]) of one eval.csv."""
    by_frames: dict[int, list[float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["domain"] == "C0":
                by_frames.setdefault(int(row["frames"]), []).append(float(row["return"]))
    frames = np.array(sorted(by_frames))
    return frames, np.array([[[np.mean(by_frames[x]) / 1000.0 for x in frames]]])


def state_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The same for the JSON line that ends an ``experiments.state_control`` log."""
    curve = json.loads(path.read_text().strip().splitlines()[-1])["curve"]
    return (np.array([row["frames"] for row in curve]),
            np.array([[[row["return"] / 1000.0 for row in curve]]]))


def main() -> int:
    curves = {label: {"C0": c0_curve(path)} for label, path in CANDIDATES.items() if path.exists()}
    curves |= {label: {"C0": state_curve(path)} for label, path in STATE_CONTROL.items() if path.exists()}
    import matplotlib

    # More candidates than the default cycle's 10 colours: each its own.
    with matplotlib.rc_context({"axes.prop_cycle": matplotlib.cycler(color=matplotlib.colormaps["tab20"].colors)}):
        out = plot_sample_efficiency(curves, PILOT / "c0_curves.png", reps=10, xlabel="frames",
                                     title="cartpole_swingup, seed 0, K = 2 (C0 + C2) unless named: C0 return / 1000")
    print(f"wrote {out.relative_to(REPO)} ({len(curves)} candidates)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
