"""Closed-loop goal reaching: re-plan from the current observation every `execute` env steps."""

from __future__ import annotations

from dataclasses import dataclass

import time

import numpy as np
import torch

from lerobot_psg.evaluation.action_chunks import split_chunk, unnormalize
from lerobot_psg.evaluation.cem import CEMPlanner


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
class CEMPolicy:
    """Frozen encoder + CEM over the same checkpoint's predictor; returns the raw actions of the chunk(s) it decided
    to execute, (receding_horizon * frameskip, A). It keeps the latents it observed (one model step apart, since it
    re-plans after every chunk when history > 1) and the chunks executed between them: the predictor's context."""

    encoder: object  # FrozenEncoder with a world_model
    planner: CEMPlanner
    mean: np.ndarray
    std: np.ndarray
    history: int  # observed latents given to the predictor (CEMSettings.resolved_history)
    device: str = "cpu"

    def start(self, goal_image: np.ndarray) -> None:
        self.z_goal = self.encoder.embed(_to_chw(goal_image).to(self.device))[0]
        self.latents: list[torch.Tensor] = []
        self.chunks: list[torch.Tensor] = []
        self.planner.reset()

    @torch.no_grad()
    def __call__(self, image: np.ndarray) -> np.ndarray:
        self.latents = (self.latents + [self.encoder.embed(_to_chw(image).to(self.device))[0]])[-self.history:]
        self.chunks = self.chunks[-(len(self.latents) - 1):] if len(self.latents) > 1 else []  # those between them
        chunk_dim = self.planner.init_std.shape[0]
        context_actions = torch.stack(self.chunks) if self.chunks else torch.zeros(0, chunk_dim, device=self.device)
        planned = self.planner.plan(torch.stack(self.latents), context_actions, self.z_goal)
        if self.history > 1:  # one chunk per plan (CEMSettings.validate): the next context frame follows it
            self.chunks.append(planned[0])
        raw = planned.cpu().numpy().astype(np.float64).reshape(-1, len(self.mean))  # chunks in time order
        return unnormalize(raw, self.mean, self.std)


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
    if hasattr(policy, "attach"):  # the oracles read the episode's simulator state (evaluation/oracles.py)
        policy.attach(episode)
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


@dataclass
class TimedPolicy:
    """Any policy, with the wall time of its decisions (encoding the observation and planning) summed: the planning
    cost per env step that GC-IDM and CEM are compared on. Encoding the goal once per episode is not counted."""

    policy: object
    seconds: float = 0.0

    def start(self, goal_image: np.ndarray) -> None:
        self.policy.start(goal_image)

    def attach(self, episode) -> None:
        if hasattr(self.policy, "attach"):
            self.policy.attach(episode)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        actions = self.policy(image)
        self.seconds += time.perf_counter() - t0
        return actions


def timed_success_rate(policy, episodes, max_steps: int, execute: int | None = None) -> tuple[float, float, list]:
    """(success rate, planning wall time per executed env step in ms, runs)."""
    timed = TimedPolicy(policy)
    rate, runs = success_rate(timed, episodes, max_steps, execute)
    steps = sum(r["steps"] for r in runs)
    return rate, 1000.0 * timed.seconds / max(steps, 1), runs


def success_rate(policy, episodes, max_steps: int, execute: int | None = None) -> tuple[float, list[dict]]:
    runs = [run_episode(policy, ep, max_steps, execute) for ep in episodes]
    if not runs:
        raise ValueError("no evaluation episodes")
    return float(np.mean([r["success"] for r in runs])), runs
