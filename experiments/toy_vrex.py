"""The paper's toy experiment (appendix E): a pseudo loss landscape of a 2-parameter model over
four domains, three for training and one held out, and where ERM (the mean of the training
losses) and V-REx (mean + beta * variance, VIBR's objective) put their minimum.

The point it illustrates: V-REx trades a little average training loss for equal losses across
the training domains, which moves its minimum out of the training domains' hull towards the
held-out domain.

    python -m experiments.toy_vrex   # writes docs/figures/toy_vrex.png, docs/results/toy_vrex.json
                                     # and its section of docs/results.md
"""

from __future__ import annotations

import argparse
import json
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.optimize import minimize

from experiments.results_doc import REPO, RESULTS_MD, update_section
from vibr_learner.evaluation.scores import pyplot, save_figure
from vibr_learner.training.run_dir import write_text_atomic


@dataclass(frozen=True)
class Domain:
    """One valley ``f(x, y) = ((x-a)/c)^2 + ((y-b)/c)^2 + d``: minimum d at (a, b), width c."""

    name: str
    a: float
    b: float
    c: float
    d: float
    train: bool

    def loss(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        return ((np.asarray(x) - self.a) / self.c) ** 2 + ((np.asarray(y) - self.b) / self.c) ** 2 + self.d


# Appendix E's parameters. The held-out domain is the top-right one: the paper's V-REx minimum
# moves "much closer to the top right section" while ERM's is drawn to the bottom-left domain.
DOMAINS = (
    Domain("D1 bottom-left", a=1.0, b=1.0, c=1.0, d=0.0, train=True),
    Domain("D2 bottom-right", a=2.0, b=1.0, c=0.75, d=0.25, train=True),
    Domain("D3 top-left", a=1.0, b=2.0, c=0.75, d=0.25, train=True),
    Domain("D4 top-right", a=2.0, b=2.0, c=0.5, d=0.4, train=False),
)
TRAIN = tuple(d for d in DOMAINS if d.train)
BETAS = (0.5, 1.0, 5.0)
EXTENT = (0.0, 3.0)  # the plotted square of parameter space

Objective = Callable[[np.ndarray, np.ndarray], np.ndarray]


def training_losses(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """``[num_train_domains, ...]`` losses of the training domains."""
    return np.stack([d.loss(x, y) for d in TRAIN])


def erm(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """Mean training loss (equal weight per domain: equal sampling)."""
    return training_losses(x, y).mean(axis=0)


def vrex(beta: float) -> Objective:
    """Mean training loss + beta * population variance of the training losses (V-REx, VIBR)."""
    def objective(x, y):
        losses = training_losses(x, y)
        return losses.mean(axis=0) + beta * losses.var(axis=0)
    return objective


def min_over_domains(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """All four valleys at once (a picture, not an objective)."""
    return np.stack([d.loss(x, y) for d in DOMAINS]).min(axis=0)


def global_minimum(objective: Objective, lo: float = -2.0, hi: float = 5.0, n: int = 701) -> np.ndarray:
    """The global minimum: the best point of a grid, refined by Nelder-Mead."""
    grid = np.linspace(lo, hi, n)
    gx, gy = np.meshgrid(grid, grid)
    values = objective(gx, gy)
    i = np.unravel_index(np.argmin(values), values.shape)
    result = minimize(lambda p: float(objective(p[0], p[1])), x0=[gx[i], gy[i]], method="Nelder-Mead",
                      options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 10_000})
    return np.asarray(result.x)


def minima_table(betas: tuple[float, ...] = BETAS) -> list[dict]:
    """One row per objective (ERM, then V-REx per beta): its minimum, each domain's loss there, and
    the spread (population variance and range) of the training domains' losses there."""
    rows = []
    for name, beta, objective in [("ERM", 0.0, erm)] + [(f"V-REx beta={b:g}", b, vrex(b)) for b in betas]:
        x, y = global_minimum(objective)
        train = training_losses(x, y)
        rows.append({
            "objective": name, "beta": beta, "x": float(x), "y": float(y),
            "objective_value": float(objective(x, y)),
            "loss": {d.name: float(d.loss(x, y)) for d in DOMAINS},
            "train_variance": float(train.var()), "train_range": float(train.max() - train.min()),
        })
    return rows


def table_markdown(rows: list[dict]) -> str:
    names = [d.name + ("" if d.train else " (held out)") for d in DOMAINS]
    lines = ["| objective | minimum (x, y) | " + " | ".join(names) + " | var of train losses | range of train losses |",
             "|---" * (len(names) + 4) + "|"]
    for r in rows:
        cells = [f"{r['loss'][d.name]:.4f}" for d in DOMAINS]
        lines.append(f"| {r['objective']} | ({r['x']:.4f}, {r['y']:.4f}) | " + " | ".join(cells)
                     + f" | {r['train_variance']:.4f} | {r['train_range']:.4f} |")
    return "\n".join(lines)


def plot_landscapes(rows: list[dict], path: Path, n: int = 400) -> Path:
    """min over domains | ERM | V-REx per beta, tanh of the loss as in the paper, minima marked."""
    plt = pyplot()
    grid = np.linspace(*EXTENT, n)
    gx, gy = np.meshgrid(grid, grid)
    panels = [("min over domains", min_over_domains, None), ("ERM (beta=0)", erm, rows[0])]
    panels += [(f"V-REx beta={r['beta']:g}", vrex(r["beta"]), r) for r in rows[1:]]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 3.6))
    for ax, (title, objective, row) in zip(axes, panels):
        image = ax.imshow(np.tanh(objective(gx, gy)), origin="lower", extent=(*EXTENT, *EXTENT), cmap="viridis")
        fig.colorbar(image, ax=ax, shrink=0.75)
        for d in DOMAINS:
            if d.train:
                ax.plot(d.a, d.b, "o", color="red", ms=7, mec="k")
            else:
                ax.plot(d.a, d.b, "*", color="lime", ms=14, mec="k")
        if row is not None:
            marker, colour = ("s", "blue") if row["beta"] == 0 else ("^", "white")
            ax.plot(row["x"], row["y"], marker, color=colour, ms=9, mec="k")
        ax.set_title(title)
        ax.set_xlabel("x")
    axes[0].set_ylabel("y")
    fig.suptitle("colour: tanh(loss); red: training-domain minima, green star: held-out domain, "
                 "blue square: ERM minimum, white triangle: V-REx minimum", fontsize=9)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--figure", type=Path, default=REPO / "docs" / "figures" / "toy_vrex.png")
    parser.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "toy_vrex.json")
    parser.add_argument("--results-md", type=Path, default=RESULTS_MD)
    args = parser.parse_args(argv)

    rows = minima_table()
    write_text_atomic(args.json, json.dumps({"domains": [d.__dict__ for d in DOMAINS], "minima": rows}, indent=2))
    plot_landscapes(rows, args.figure)
    table = table_markdown(rows)
    print(table)
    figure = Path(args.figure).resolve()
    rel = figure.relative_to(args.results_md.resolve().parent) if figure.is_relative_to(
        args.results_md.resolve().parent) else figure
    update_section("toy_vrex", f"""
## Toy experiment: ERM vs V-REx loss landscape (paper, appendix E)

Command: `source ros_ws/env.bash && python -m experiments.toy_vrex` (deterministic; the minima take under a
second, the imports of torch and rliable some seconds;
machine: {platform.machine()} CPU, {platform.python_implementation()} {platform.python_version()}).
Domains `f(x,y) = ((x-a)/c)^2 + ((y-b)/c)^2 + d` with the paper's (a, b, c, d); D1-D3 train, D4 is held
out. V-REx is `mean + beta * var` (population variance) of the three training losses. Minima: grid
search then Nelder-Mead. Data: `docs/results/toy_vrex.json`.

{table}

ERM's minimum lies inside the training domains' triangle, pulled towards the wide bottom-left valley;
as beta grows the V-REx minimum moves along the diagonal towards the held-out top-right valley (for
beta=5 outside the triangle x+y<=3), the training losses get closer to each other (lower variance and
range) and the held-out domain's loss falls, at the price of a higher loss on D1.

![toy landscape]({rel})
""", args.results_md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
