"""Closed-loop goal reaching: re-plan from the current observation every `execute` env steps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lerobot_psg.evaluation.action_chunks import split_chunk, unnormalize


def _to_chw(image: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(image)).permute(2, 0, 1).unsqueeze(0)


@dataclass
class GCIDMPolicy:
    """Frozen encoder + trained GC-IDM; returns the chunk's raw actions, (chunk, A)."""

    encoder: object  # FrozenEncoder
    planner: torch.nn.Module
    mean: np.ndarray
    std: np.ndarray
    chunk: int
    device: str = "cpu"

    def start(self, goal_image: np.ndarray) -> None:
        self.z_goal = self.encoder.embed(_to_chw(goal_image).to(self.device))

    @torch.no_grad()
    def __call__(self, image: np.ndarray) -> np.ndarray:
        z = self.encoder.embed(_to_chw(image).to(self.device))
        out = self.planner(z, self.z_goal)[0].cpu().numpy().astype(np.float64)
        return unnormalize(split_chunk(out, self.chunk), self.mean, self.std)


@dataclass
class RandomPolicy:
    """The floor: independent Gaussian actions with the demonstrations' per-dimension mean and std, clipped to
    the range the demonstrations cover."""

    mean: np.ndarray
    std: np.ndarray
    low: np.ndarray
    high: np.ndarray
    chunk: int
    seed: int = 0

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)

    def start(self, goal_image: np.ndarray) -> None:
        pass

    def __call__(self, image: np.ndarray) -> np.ndarray:
        a = self.rng.normal(self.mean, self.std, size=(self.chunk, len(self.mean)))
        return np.clip(a, self.low, self.high)


class EpisodeAborted(RuntimeError):
    """The simulator gave up (e.g. MuJoCo's 'physics state is invalid' under wild actions): a failed episode."""


def run_episode(policy, episode, max_steps: int, execute: int | None = None) -> dict:
    """One goal-reaching episode; success as soon as the env reports it. `execute`: actions of each chunk run
    before re-planning (None: the whole chunk)."""
    image, goal = episode.reset()
    policy.start(goal)
    steps = 0
    while steps < max_steps:
        actions = policy(image)
        for a in actions[: execute or len(actions)]:
            try:
                image, success = episode.step(a)
            except EpisodeAborted as e:
                return {"episode": episode.name, "success": False, "steps": steps, "aborted": str(e)}
            steps += 1
            if success:
                return {"episode": episode.name, "success": True, "steps": steps}
            if steps >= max_steps:
                break
    return {"episode": episode.name, "success": False, "steps": steps}


def success_rate(policy, episodes, max_steps: int, execute: int | None = None) -> tuple[float, list[dict]]:
    runs = [run_episode(policy, ep, max_steps, execute) for ep in episodes]
    if not runs:
        raise ValueError("no evaluation episodes")
    return float(np.mean([r["success"] for r in runs])), runs
