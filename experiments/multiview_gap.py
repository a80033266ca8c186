"""A multi-view experiment that tests the paper's claim on CPU in minutes: do the VIBR critic
objectives generalize better to observers held out from training than ERM and DrQ?

The task: a 2-D point mass, ``s' = clip(s + 0.15 a, -1, 1)``, reward ``1 - |s'| / sqrt(2)``
(in [0, 1]), 40 steps an episode, so the normalized return is the mean reward. An observer sees
``R [s; sigma W xi_t]``: the state plus ``NUISANCE_DIMS`` distractor dimensions driven by its own
AR(1) source ``xi_t`` through a random mixing ``W`` (its "background video"), all rotated by one
fixed random orthogonal ``R`` (a camera that entangles state and nuisance like pixels). Domains
mirror the curriculum: C0 has no nuisance; C1..C4 play 2, 4, 8, 50 videos at nuisance scale
sigma 0.5, 1, 2, 3, the videos drawn from a train pool or a disjoint eval pool. Training sees
K = 2 views of every state: a C0 observer and a C2 observer of the train split (a video per
episode); evaluation gives every episode its own eval-split observer, so every evaluated
observer of C1..C4 is held out.

The agent is VIBR-SAC with a small MLP encoder instead of the conv stack: the actor, critic and
tanh-Gaussian sampling of ``vibr_learner.agent.networks`` and the critic objectives of
``vibr_learner.agent.objectives`` (``vibr``, ``erm``, ``drq``) as the image agent uses them
(the critic trains the encoder, the actor works on detached features, acting while training
keeps the per-view candidate with the highest mean min-Q). DrQ's random shift has no vector
analogue, so ``drq`` here is its objective alone (each view regressed onto its own view's
target, no cross-view term).

    python -m experiments.multiview_gap            # 3 algos x 5 seeds, a few minutes on 2 cores
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from vibr_learner.cpu_threads import cpu_model
from experiments.results_doc import REPO, RESULTS_MD, update_section
from vibr_learner.evaluation import scores as ev
from vibr_learner.agent.config import AgentConfig
from vibr_learner.agent.networks import Actor, Critic, init_weights, sample_action
from vibr_learner.agent.objectives import CriticTerms, get_objective
from vibr_learner.training.run_dir import write_text_atomic

STATE_DIM = 2
ACTION_DIM = 2
NUISANCE_DIMS = 8  # distractor dimensions of every observation
NUISANCE_SOURCES = 4  # dimension of each observer's AR(1) "video"
EPISODE_STEPS = 40
# domain: (number of videos, nuisance scale sigma); the video counts are the curriculum's.
DOMAINS = {"C0": (0, 0.0), "C1": (2, 0.5), "C2": (4, 1.0), "C3": (8, 2.0), "C4": (50, 3.0)}
MAX_VIDEOS = max(n for n, _ in DOMAINS.values())
SPLITS = ("train", "eval")
TRAIN_DOMAINS = ("C0", "C2")
ALGOS = ("vibr", "erm", "drq")


def vector_agent() -> AgentConfig:
    """The image agent's hyperparameters, sized for 2-D control from 10-D vectors (its own values
    of the image agent's settings, not new settings); ``algo`` comes per run."""
    return AgentConfig(gamma=0.95, lr=1e-3, tau=0.01, hidden_dim=64, feature_dim=16, init_temperature=0.1, beta=1.0)


@dataclass(frozen=True)
class Config:
    """Budget of one training run, the agent's hyperparameters and the MLP encoder's width."""

    steps: int = 1500  # environment steps (37.5 episodes)
    initial_steps: int = 300  # random actions before the first update
    batch_size: int = 128
    agent: AgentConfig = field(default_factory=vector_agent)
    repr_dim: int = 64  # the MLP encoder's output (the image agent's conv stack has its own)
    eval_every: int = 300
    eval_episodes: int = 20  # per domain, each with its own held-out observer


class PointMass:
    """The control task, batched over N episodes (numpy)."""

    @staticmethod
    def reset(n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, (n, STATE_DIM))

    @staticmethod
    def step(state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nxt = np.clip(state + 0.15 * np.clip(action, -1.0, 1.0), -1.0, 1.0)
        return nxt, 1.0 - np.linalg.norm(nxt, axis=-1) / math.sqrt(2.0)


def video_pool(split: str) -> np.ndarray:
    """The split's "background videos": ``MAX_VIDEOS`` mixings ``W [D, m]``, fixed like a data set
    (not per seed); the train and eval pools are disjoint draws."""
    rng = np.random.default_rng([2024, SPLITS.index(split)])
    return rng.normal(size=(MAX_VIDEOS, NUISANCE_DIMS, NUISANCE_SOURCES)) / math.sqrt(NUISANCE_SOURCES)


class Observers:
    """N observers (one per episode) of one domain and split: each plays one of the domain's
    videos (the first ``num_videos`` of the split's pool, as DCS nests its domains), i.e. its
    mixing ``W``, driven by its own AR(1) source ``xi``; all seen through one camera ``R``."""

    CAMERA = np.linalg.qr(np.random.default_rng(1234).normal(size=(STATE_DIM + NUISANCE_DIMS,) * 2))[0]

    def __init__(self, n: int, domain: str, split: str, rng: np.random.Generator) -> None:
        num_videos, self.sigma = DOMAINS[domain]
        self.rng = rng
        self.mixing = np.zeros((n, NUISANCE_DIMS, NUISANCE_SOURCES))
        if num_videos:
            self.mixing = video_pool(split)[rng.integers(0, num_videos, n)]
        self.source = rng.normal(size=(n, NUISANCE_SOURCES))

    def observe(self, state: np.ndarray) -> np.ndarray:
        nuisance = self.sigma * np.einsum("ndm,nm->nd", self.mixing, self.source)
        return np.concatenate([state, nuisance], axis=-1) @ self.CAMERA.T

    def advance(self) -> None:
        self.source = 0.9 * self.source + math.sqrt(1 - 0.81) * self.rng.normal(size=self.source.shape)


class VectorVIBRSAC(nn.Module):
    """VIBR-SAC on vectors: MLP encoder (trained by the critic), the image agent's actor and critic."""

    def __init__(self, obs_dim: int, algo: str, cfg: Config, seed: int) -> None:
        super().__init__()
        torch.manual_seed(seed)
        self.cfg = a = cfg.agent
        self.objective = get_objective(algo)
        self.encoder = nn.Sequential(nn.Linear(obs_dim, cfg.repr_dim), nn.ReLU())
        self.encoder.apply(init_weights)
        self.actor = Actor(cfg.repr_dim, ACTION_DIM, a.feature_dim, a.hidden_dim, a.log_std_min, a.log_std_max)
        self.critic = Critic(cfg.repr_dim, ACTION_DIM, a.feature_dim, a.hidden_dim)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(a.init_temperature)))
        self.critic_opt = torch.optim.Adam([*self.encoder.parameters(), *self.critic.parameters()], lr=a.lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=a.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=a.lr)
        self.heads = [*self.critic.q1.parameters(), *self.critic.q2.parameters()]

    def sample(self, rep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, log_std = self.actor(rep)
        return sample_action(mu, log_std, torch.randn_like(mu))

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions [N, A] from single views [N, obs_dim] (as deployed)."""
        return self.actor.mean_action(self.encoder(torch.as_tensor(obs, dtype=torch.float32))).numpy()

    @torch.no_grad()
    def explore(self, views: np.ndarray) -> np.ndarray:
        """One sampled candidate per view [K, obs_dim]; the one with the highest mean min-Q kept."""
        rep = self.encoder(torch.as_tensor(views, dtype=torch.float32))
        candidates, _ = self.sample(rep)
        return candidates[self.critic.mean_min_q(self.critic.trunk(rep)[None], candidates[None])[0].argmax()].numpy()

    def update(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor) -> None:
        """obs, next_obs [B, K, obs_dim]; the episodes end by time limit only, so no terminal."""
        b, k = obs.shape[:2]
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            next_rep = self.encoder(next_obs.flatten(0, 1))
            next_action, next_log_prob = self.sample(next_rep)
            soft = self.critic_target(next_rep, next_action).min(dim=0).values - alpha * next_log_prob.squeeze(-1)
            target = reward[:, None] + self.cfg.gamma * soft.view(b, k)
        rep = self.encoder(obs.flatten(0, 1))
        features = self.critic.trunk(rep)
        q = self.critic.heads(features, action.repeat_interleave(k, dim=0))
        terms = CriticTerms(q=q.view(2, b, k).transpose(1, 2), target=target.t(),
                            features=features.view(b, k, -1).transpose(0, 1))
        critic_loss = self.objective.loss(terms, self.cfg.beta, self.cfg.fm_weight)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        for p in self.heads:
            p.requires_grad_(False)
        rep = rep.detach()
        policy_action, log_prob = self.sample(rep)
        with torch.no_grad():
            critic_features = self.critic.trunk(rep)
        policy_q = self.critic.heads(critic_features, policy_action).min(dim=0).values
        actor_loss = (alpha * log_prob.squeeze(-1) - policy_q).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        for p in self.heads:
            p.requires_grad_(True)

        alpha_loss = (self.log_alpha.exp() * (-log_prob.detach().squeeze(-1) + ACTION_DIM)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), self.cfg.tau)


def evaluate(agent: VectorVIBRSAC, episodes: int, seed: int) -> dict[str, float]:
    """Mean normalized return per domain, each episode seen by its own eval-split observer."""
    scores = {}
    for d, domain in enumerate(DOMAINS):
        rng = np.random.default_rng([seed, 1, d])
        state = PointMass.reset(episodes, rng)
        observers = Observers(episodes, domain, "eval", rng)
        total = np.zeros(episodes)
        for _ in range(EPISODE_STEPS):
            state, reward = PointMass.step(state, agent.act(observers.observe(state)))
            observers.advance()
            total += reward
        scores[domain] = float(np.mean(total / EPISODE_STEPS))
    return scores


def train(algo: str, seed: int, cfg: Config, bar: tqdm | None = None) -> dict:
    """One run: returns its evaluation curve ``{domain: [score at each eval step]}`` and the steps.

    Runs on one torch thread (fastest for these tiny networks, and reproducible) with its own
    torch random stream; the caller's thread count and torch RNG are left as they were."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.random.fork_rng(devices=[]):
            return _train(algo, seed, cfg, bar)
    finally:
        torch.set_num_threads(threads)


def _train(algo: str, seed: int, cfg: Config, bar: tqdm | None) -> dict:
    rng = np.random.default_rng([seed, 0])  # the train split
    obs_dim = STATE_DIM + NUISANCE_DIMS
    agent = VectorVIBRSAC(obs_dim, algo, cfg, seed)
    k = len(TRAIN_DOMAINS)
    obs_buf = np.zeros((cfg.steps, k, obs_dim), np.float32)
    next_buf = np.zeros_like(obs_buf)
    act_buf = np.zeros((cfg.steps, ACTION_DIM), np.float32)
    rew_buf = np.zeros(cfg.steps, np.float32)
    curve: dict[str, list[float]] = {d: [] for d in DOMAINS}
    steps: list[int] = []
    for t in range(cfg.steps):
        if t % EPISODE_STEPS == 0:  # a new episode: new state, each training observer picks a video
            state = PointMass.reset(1, rng)
            train_observers = [Observers(1, d, "train", rng) for d in TRAIN_DOMAINS]
        views = np.concatenate([o.observe(state) for o in train_observers])  # [K, obs_dim]
        action = rng.uniform(-1, 1, ACTION_DIM) if t < cfg.initial_steps else agent.explore(views)
        state, reward = PointMass.step(state, action[None])
        for o in train_observers:
            o.advance()
        obs_buf[t], act_buf[t], rew_buf[t] = views, action, reward[0]
        next_buf[t] = np.concatenate([o.observe(state) for o in train_observers])
        if t >= cfg.initial_steps:
            idx = rng.integers(0, t + 1, cfg.batch_size)
            agent.update(torch.from_numpy(obs_buf[idx]), torch.from_numpy(act_buf[idx]),
                         torch.from_numpy(rew_buf[idx]), torch.from_numpy(next_buf[idx]))
        if (t + 1) % cfg.eval_every == 0 or t + 1 == cfg.steps:
            steps.append(t + 1)
            for domain, score in evaluate(agent, cfg.eval_episodes, seed).items():
                curve[domain].append(score)
        if bar is not None:
            bar.update(1)
    return {"algo": algo, "seed": seed, "steps": steps, "curve": curve,
            "final": {d: c[-1] for d, c in curve.items()}}


def run_experiment(algos: tuple[str, ...], seeds: int, cfg: Config) -> list[dict]:
    runs = []
    with tqdm(total=len(algos) * seeds * cfg.steps, unit="step", unit_scale=True, dynamic_ncols=True,
              desc="multiview_gap") as bar:
        for seed in range(seeds):  # seeds outermost: a cut-short run still has every algo
            for algo in algos:
                bar.set_postfix_str(f"{algo} seed {seed}", refresh=False)
                runs.append(train(algo, seed, cfg, bar))
    return runs


def summarize(runs: list[dict], reps: int) -> tuple[dict, dict]:
    """Curriculum summary per algo over seeds (one task), and its sample-efficiency curves."""
    summary, curves = {}, {}
    for algo in dict.fromkeys(r["algo"] for r in runs):
        mine = [r for r in runs if r["algo"] == algo]
        scores = {d: np.array([[r["final"][d]] for r in mine]) for d in DOMAINS}
        summary[algo] = ev.curriculum_summary(scores, reps=reps)
        curves[algo] = {d: (np.array(mine[0]["steps"]), np.array([[r["curve"][d]] for r in mine]))
                        for d in DOMAINS}
    return summary, curves


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS))
    parser.add_argument("--steps", type=int, default=Config.steps)
    parser.add_argument("--reps", type=int, default=ev.DEFAULT_REPS)
    parser.add_argument("--out", type=Path, default=REPO / "docs", help="writes results/ and figures/ under it")
    parser.add_argument("--results-md", type=Path, default=RESULTS_MD)
    args = parser.parse_args(argv)
    cfg = dataclasses.replace(Config(), steps=args.steps, eval_every=min(Config.eval_every, args.steps))
    started = time.monotonic()
    runs = run_experiment(tuple(args.algos), args.seeds, cfg)
    wall = time.monotonic() - started
    summary, curves = summarize(runs, args.reps)
    figure = ev.plot_curriculum(summary, args.out / "figures" / "multiview_gap.png",
                                title=f"point mass, held-out observers, {args.seeds} seeds")
    efficiency = ev.plot_sample_efficiency(curves, args.out / "figures" / "multiview_gap_curves.png", reps=args.reps,
                                           title="IQM over seeds during training, per evaluation domain",
                                           xlabel="environment steps")
    machine = f"{cpu_model()} ({platform.node()}), 1 torch thread"
    write_text_atomic(args.out / "results" / "multiview_gap.json", json.dumps({
        "config": dataclasses.asdict(cfg), "seeds": args.seeds, "wall_s": round(wall, 1), "machine": machine,
        "domains": {d: {"videos": n, "sigma": sg} for d, (n, sg) in DOMAINS.items()}, "train_domains": TRAIN_DOMAINS,
        "summary": ev.summary_to_dict(summary), "runs": runs}, indent=2))
    table = ev.summary_markdown(summary)
    print(table)
    docs = args.results_md.resolve().parent
    rel = [p.resolve().relative_to(docs) if p.resolve().is_relative_to(docs) else p for p in (figure, efficiency)]
    command = "python -m experiments.multiview_gap" + (f" --seeds {args.seeds}" if args.seeds != 5 else "") + (
        f" --steps {args.steps}" if args.steps != Config.steps else "")
    update_section("multiview_gap", f"""
## Multi-view generalization on held-out observers (vector task, CPU)

Command: `source ros_ws/env.bash && {command}`; {wall / 60:.1f} min wall time on {machine}
(machine shared with other jobs, so the time is noisy). Task and observers: see the docstring of
`experiments/multiview_gap.py` — a 2-D point mass seen through 8 distractor dimensions driven by
each observer's own AR(1) source through its "video" (a mixing W); domains (videos, sigma) =
{", ".join(f"{d} ({n}, {sg:g})" for d, (n, sg) in DOMAINS.items())}, videos drawn from disjoint train and eval
pools. Training views: one C0 and one C2 observer (train split, a video per episode); every
evaluation episode has its own eval-split observer, so the observers of C1..C4 are held out.
{cfg.steps} environment steps
({cfg.steps - cfg.initial_steps} updates, batch {cfg.batch_size}) per run, {args.seeds} seeds per algo,
{cfg.eval_episodes} episodes per domain; scores are normalized returns (mean reward, in [0, 1]);
IQM over seeds with 95% stratified bootstrap intervals ({args.reps} reps). Data:
`docs/results/multiview_gap.json`.

{table}
Verdict (from the intervals): {" ".join(ev.separation(summary, "vibr", m, ev.AGGREGATE) for m in ("iqm", "gap"))
                                 if "vibr" in summary else "vibr not run"}

![multi-view gap]({rel[0]})
![multi-view curves]({rel[1]})
""", args.results_md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
