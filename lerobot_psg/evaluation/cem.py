"""CEM: goal reaching by planning over the world model's predictor (LeWM's planner), no planner training.

Each call samples action-chunk sequences (H model steps, one chunk of `frameskip` env actions each) from a diagonal
Gaussian, rolls every sequence out with the predictor from the current latent (and the observed history the
predictor was trained with), scores it by the squared distance of its last predicted latent to the goal latent,
refits the Gaussian to the best `elites` sequences, and after `iterations` rounds returns the mean's first chunk(s)
(model-predictive control: re-plan from the next observation, warm-started with the rest of the plan).

Actions live where the predictor learned them: LeRobot's MEAN_STD-normalized space (evaluation/action_chunks.py),
so the Gaussian starts at the demonstrations' mean (0 there) with `init_std` times their std (about 1 there).

Defaults are LeWM's CEM settings (stable-worldmodel's CEMSolver as LeWM's eval configs instantiate it:
num_samples=300, topk=30, n_steps=30, var_scale=1.0; plan_config horizon=5 with action_block = frameskip), except
when to re-plan: LeWM's configs plan from the current frame alone (history_size 1) and execute the whole plan
(receding_horizon 5); here the default re-plans after every chunk, the usual MPC loop, which also lets the predictor
see the observed history it was trained on. `receding_horizon=5` (history then defaults to 1) is LeWM's loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class CEMSettings:
    horizon: int = 5  # planned model steps (action chunks); LeWM: horizon 5
    samples: int = 300  # action sequences rolled out per iteration; LeWM: num_samples 300
    elites: int = 30  # best sequences the Gaussian is refit to; LeWM: topk 30
    iterations: int = 30  # sample / refit rounds per env decision; LeWM: n_steps 30
    init_std: float = 1.0  # initial std, in units of the demonstrations' action std; LeWM: var_scale 1.0
    receding_horizon: int = 1  # planned chunks executed before re-planning (1..horizon)
    # Observed latents the predictor gets as context (the last ones, a model step apart). None: its whole context
    # (num_frames - 1) when re-planning every chunk, else 1 (the frames between two plans are never observed).
    history: int | None = None

    def validate(self) -> None:
        problems = []
        if self.horizon < 1:
            problems.append(f"--cem.horizon={self.horizon}: plan at least 1 model step")
        if self.iterations < 1:
            problems.append(f"--cem.iterations={self.iterations}: run at least 1 iteration")
        if self.elites < 2:
            problems.append(f"--cem.elites={self.elites}: a std is refit to the elites, so keep at least 2")
        if self.elites > self.samples:
            problems.append(f"--cem.elites={self.elites} > --cem.samples={self.samples}: the elites are a subset "
                            "of the samples; lower --cem.elites or raise --cem.samples")
        if not self.init_std > 0:
            problems.append(f"--cem.init_std={self.init_std}: the initial std must be positive")
        if not 1 <= self.receding_horizon <= self.horizon:
            problems.append(f"--cem.receding_horizon={self.receding_horizon}: execute between 1 and --cem.horizon="
                            f"{self.horizon} planned chunks")
        if self.history is not None and self.history < 1:
            problems.append(f"--cem.history={self.history}: the predictor needs at least the current latent")
        if self.history is not None and self.history > 1 and self.receding_horizon > 1:
            problems.append(f"--cem.history={self.history} with --cem.receding_horizon={self.receding_horizon}: "
                            "observed history needs a re-plan every chunk (the predictor's context frames are one "
                            "model step apart); use --cem.receding_horizon=1 or --cem.history=1")
        if problems:
            raise ValueError("bad CEM settings: " + "; ".join(problems))

    def resolved_history(self, context_frames: int) -> int:
        if self.history is None:
            return context_frames if self.receding_horizon == 1 else 1
        if self.history > context_frames:
            raise ValueError(f"--cem.history={self.history} exceeds the predictor's context of {context_frames} "
                             "frames; lower it (or leave it unset for the whole context)")
        return self.history


class CEMPlanner:
    """The optimizer, for one world model. `plan` keeps the unexecuted rest of its plan to warm-start the next call;
    `reset` forgets it (a new episode).

    world_model: anything with `rollout(latents (B, c, D), actions (B, c + H - 1, chunk)) -> (B, H, D)` and
    `cfg.context_frames` (lerobot_psg.world_model.WorldModel)."""

    def __init__(self, world_model, settings: CEMSettings, action_std: np.ndarray, low: np.ndarray | None = None,
                 high: np.ndarray | None = None, seed: int = 0, device: str = "cpu"):
        settings.validate()
        self.model, self.settings, self.device = world_model, settings, device
        def as_t(v):
            return None if v is None else torch.as_tensor(np.asarray(v), dtype=torch.float32, device=device)

        self.init_std = settings.init_std * as_t(action_std)  # (chunk,) normalized units
        # Samples are clipped to the range the demonstrations cover: the predictor never saw actions beyond it, and
        # its guesses there would be what CEM exploits.
        self.low, self.high = as_t(low), as_t(high)
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.warm: torch.Tensor | None = None  # (H, chunk) mean for the next call
        self.costs: list[float] = []  # the last call's best sampled cost per iteration

    def reset(self) -> None:
        self.warm = None

    def _clip(self, actions: torch.Tensor) -> torch.Tensor:
        if self.low is None:
            return actions
        return torch.maximum(torch.minimum(actions, self.high), self.low)

    def cost(self, context: torch.Tensor, context_actions: torch.Tensor, goal: torch.Tensor,
             plans: torch.Tensor) -> torch.Tensor:
        """(S,) cost of S planned sequences (S, H, chunk) from context latents (c, D) joined by (c - 1, chunk)
        executed chunks.

        The squared distance of the *last* predicted latent to the goal, as LeWM scores plans: the goal is where the
        arm should be once the plan ends, and an every-step sum would also reward plans that approach early, which
        penalizes detours (around an obstacle, or a cube that must be lifted before it moves)."""
        s = plans.shape[0]
        latents = context.unsqueeze(0).expand(s, -1, -1)
        actions = torch.cat([context_actions.unsqueeze(0).expand(s, -1, -1), plans], dim=1)
        pred = self.model.rollout(latents, actions)
        return ((pred[:, -1] - goal) ** 2).sum(-1)

    @torch.no_grad()
    def plan(self, context: torch.Tensor, context_actions: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(receding_horizon, chunk) normalized chunks to execute now. context (c, D) observed latents, oldest
        first, the current one last; context_actions (c - 1, chunk) the chunks executed between them; goal (D,)."""
        cfg = self.settings
        if context_actions.shape[0] != context.shape[0] - 1:
            raise ValueError(f"{context.shape[0]} context latents need {context.shape[0] - 1} action chunks between "
                             f"them, got {context_actions.shape[0]}")
        chunk = self.init_std.shape[0]
        mean = self.warm if self.warm is not None else torch.zeros(cfg.horizon, chunk, device=self.device)
        std = self.init_std.expand(cfg.horizon, chunk)  # the spread restarts wide: the scene may have changed
        self.costs = []
        for _ in range(cfg.iterations):
            noise = torch.randn(cfg.samples, cfg.horizon, chunk, generator=self.generator, device=self.device)
            plans = self._clip(mean + std * noise)
            plans[0] = mean  # the current mean always competes (as LeWM's solver does)
            cost = self.cost(context, context_actions, goal, plans)
            order = torch.argsort(cost)[: cfg.elites]
            elites = plans[order]
            mean, std = elites.mean(0), elites.std(0)
            self.costs.append(float(cost[order[0]]))
        k = cfg.receding_horizon
        # Warm start: the plan's unexecuted chunks, then the prior mean (0) for the steps it did not cover.
        self.warm = torch.cat([mean[k:], torch.zeros(k, chunk, device=self.device)])
        return mean[:k]
