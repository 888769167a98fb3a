"""GC-IDM: an amortized goal-conditioned inverse-dynamics planner on frozen latents (paper Sec. 4.4).

pi(z_t, z_g) -> the next action chunk (a_t .. a_{t+k-1}, normalized with the dataset's MEAN_STD stats).
An MLP of 3 hidden layers, 512 units, whose every layer is modulated by the goal through AdaLN-Zero (shift, scale
and gate from the goal embedding, zero-initialized, so the planner starts goal-blind and learns to use the goal).
Trained by regression on demonstrations with hindsight goals: the goal of frame t is a later frame of the same
demonstration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


class GoalModulatedLayer(nn.Module):
    def __init__(self, hidden: int):
        super().__init__()
        self.norm = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(hidden, hidden)
        self.act = nn.GELU()
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 3 * hidden))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(self, h: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        shift, scale, gate = self.modulation(goal).chunk(3, dim=-1)
        return h + gate * self.act(self.linear(self.norm(h) * (1 + scale) + shift))


class GCIDM(nn.Module):
    def __init__(self, latent_dim: int, chunk_dim: int, hidden: int = 512, depth: int = 3):
        super().__init__()
        self.register_buffer("z_mean", torch.zeros(latent_dim))
        self.register_buffer("z_std", torch.ones(latent_dim))
        self.inp = nn.Linear(latent_dim, hidden)
        # The goal is embedded from the goal latent and the current one: what is left to do depends on both.
        self.goal = nn.Sequential(nn.Linear(2 * latent_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
        self.layers = nn.ModuleList(GoalModulatedLayer(hidden) for _ in range(depth))
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, chunk_dim))

    def set_latent_statistics(self, z: np.ndarray) -> None:
        self.z_mean.copy_(torch.as_tensor(z.mean(0), dtype=torch.float32))
        self.z_std.copy_(torch.as_tensor(np.where(z.std(0) > 1e-6, z.std(0), 1.0), dtype=torch.float32))

    def forward(self, z: torch.Tensor, z_goal: torch.Tensor) -> torch.Tensor:
        z, z_goal = (z - self.z_mean) / self.z_std, (z_goal - self.z_mean) / self.z_std
        g = self.goal(torch.cat([z, z_goal], dim=-1))
        h = self.inp(z)
        for layer in self.layers:
            h = layer(h, g)
        return self.out(h)


@dataclass
class PlannerData:
    """Frames t usable for training (their chunk a_t..a_{t+k-1} lies inside the episode), per episode."""

    latents: np.ndarray  # (N, D) latents of every frame
    actions: np.ndarray  # (N, A) normalized actions
    episode: np.ndarray  # (N,)
    chunk: int

    def starts_and_ends(self, episodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Start positions t and the last position of each t's episode, for frames of `episodes`."""
        ts, ends = [], []
        for e in episodes:
            pos = np.flatnonzero(self.episode == e)
            if len(pos) <= self.chunk:
                continue
            last = pos[-1]
            t = pos[: len(pos) - self.chunk]  # goal strictly later than t, chunk inside the episode
            ts.append(t)
            ends.append(np.full(len(t), last))
        if not ts:
            raise ValueError(f"no training episode is longer than the action chunk ({self.chunk} steps)")
        return np.concatenate(ts), np.concatenate(ends)

    def chunk_targets(self, t: np.ndarray) -> np.ndarray:
        return self.actions[t[:, None] + np.arange(self.chunk)[None]].reshape(len(t), -1)


def sample_goals(t: np.ndarray, last: np.ndarray, rng: np.random.Generator, max_offset: int | None) -> np.ndarray:
    """A later frame of the same demonstration, uniform over (t, min(last, t + max_offset)]."""
    hi = last if max_offset is None else np.minimum(last, t + max_offset)
    return t + 1 + (rng.random(len(t)) * (hi - t)).astype(np.int64)


@dataclass
class PlannerTraining:
    hidden: int = 512
    depth: int = 3
    batch_size: int = 256
    lr: float = 3e-4
    weight_decay: float = 1e-4
    max_goal_offset: int | None = None  # None: any later frame of the demonstration


def train_gcidm(data: PlannerData, episodes: np.ndarray, epochs: list[int], cfg: PlannerTraining, seed: int,
                device: str = "cpu", progress=None) -> dict[int, dict]:
    """Train one planner for max(epochs) epochs at constant LR and snapshot its weights after each requested count
    (constant LR makes the snapshot at e epochs the same as a run of e epochs). Returns epochs -> state_dict."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    t_all, last_all = data.starts_and_ends(episodes)
    model = GCIDM(data.latents.shape[1], data.chunk * data.actions.shape[1], cfg.hidden, cfg.depth).to(device)
    model.set_latent_statistics(data.latents[np.isin(data.episode, episodes)])
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    z = torch.as_tensor(data.latents, dtype=torch.float32, device=device)
    snapshots = {}
    wanted = set(epochs)
    for epoch in range(1, max(epochs) + 1):
        order = rng.permutation(len(t_all))
        goals = sample_goals(t_all, last_all, rng, cfg.max_goal_offset)  # fresh hindsight goals every epoch
        targets = torch.as_tensor(data.chunk_targets(t_all), dtype=torch.float32, device=device)
        model.train()
        for b in range(0, len(order), cfg.batch_size):
            idx = order[b:b + cfg.batch_size]
            pred = model(z[t_all[idx]], z[goals[idx]])
            loss = nn.functional.mse_loss(pred, targets[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        if progress is not None:
            progress.update(1)
        if epoch in wanted:
            snapshots[epoch] = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return snapshots


def make_planner(data: PlannerData, cfg: PlannerTraining, state_dict: dict, device: str = "cpu") -> GCIDM:
    model = GCIDM(data.latents.shape[1], data.chunk * data.actions.shape[1], cfg.hidden, cfg.depth).to(device)
    model.load_state_dict(state_dict)
    return model.eval()


@torch.no_grad()
def offline_action_mse(model: GCIDM, data: PlannerData, episodes: np.ndarray, seed: int,
                       max_goal_offset: int | None, device: str = "cpu") -> float:
    """Held-out regression error (normalized action units) with seeded hindsight goals: a cheap sanity metric."""
    t, last = data.starts_and_ends(episodes)
    goals = sample_goals(t, last, np.random.default_rng(seed), max_goal_offset)
    z = torch.as_tensor(data.latents, dtype=torch.float32, device=device)
    pred = model(z[t], z[goals]).cpu().numpy()
    return float(((pred - data.chunk_targets(t)) ** 2).mean())
