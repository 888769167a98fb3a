"""Oracles for the planning evaluation: what the harness must allow (the scripted expert), what a planner could
reach from the true state (GC-IDM on the simulator state), and a check of the instances themselves (the
demonstration's own actions). They run in the same closed loop, on the same goal instances, as the planners on
frozen latents (closed_loop.run_episode), and read the simulator through the episode (goal_envs.GoalEpisode: `env`,
`state`, `meta`, `demo_actions`) instead of the image.

  expert       OGBench's scripted cube expert (ogbench.manipspace.oracles.markov.CubeMarkovOracle, closed loop on
               the privileged state) given the goal cube pose as its target: pick the cube, carry it to the target,
               release. If it does not reach the goals within the budget, the instances or the criterion are wrong.
  demo         the recorded demonstration's actions from the start frame to the goal frame, open loop, then the
               zero (hold still) action: the replay protocol's instance check (the start state reproduces the
               recorded frame, so these actions lead to the goal again).
  gcidm_state  the GC-IDM of evaluation/gcidm.py trained on the simulator state (sim.qpos, sim.qvel) instead of a
               latent, goal = the goal frame's state: the planner's ceiling when the representation is perfect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lerobot_psg.evaluation.action_chunks import split_chunk, unnormalize

STATE_KEYS = ("sim.qpos", "sim.qvel")  # GC-IDM on true state: the full MuJoCo state of arm, gripper and cube


def _needs(episode, what: str, planner: str) -> None:
    if getattr(episode, what, None) is None:
        raise ValueError(f"--planners={planner} needs the simulator's state, which only the ogbench_cube episodes "
                         f"carry{' in the replay protocol (--protocol=replay)' if what != 'state' else ''}; drop "
                         f"{planner} from --planners for this env")


@dataclass
class ExpertPolicy:
    """OGBench's Markov cube oracle toward the episode's target cube pose, one action per call, no noise.
    `min_norm` is the oracle's own minimum step shaping (OGBench's default 0.4)."""

    seed: int = 0
    min_norm: float = 0.4

    def __post_init__(self):
        self._episodes = 0

    def attach(self, episode) -> None:
        from ogbench.manipspace.oracles.markov.cube_markov import CubeMarkovOracle

        _needs(episode, "state", "expert")
        self.episode = episode
        self.agent = CubeMarkovOracle(env=episode.env, min_norm=self.min_norm)

    def start(self, goal_image: np.ndarray) -> None:
        # The oracle draws its final arm pose from the global numpy RNG (as OGBench's data collection does).
        np.random.seed(self.seed * 100_003 + self._episodes)
        self._episodes += 1
        self.agent.reset(None, self.episode.state())

    def __call__(self, image: np.ndarray) -> np.ndarray:
        return np.clip(self.agent.select_action(None, self.episode.state()), -1.0, 1.0)[None]


class DemoPolicy:
    """The demonstration's recorded actions from the start to the goal frame, then hold still (zero action)."""

    def attach(self, episode) -> None:
        _needs(episode, "demo_actions", "demo")
        self.actions = np.asarray(episode.demo_actions, dtype=np.float64)
        self.done = False

    def start(self, goal_image: np.ndarray) -> None:
        pass

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if not self.done:
            self.done = True
            return self.actions
        return np.zeros((1, self.actions.shape[1]))


def state_vector(info: dict) -> np.ndarray:
    """The live counterpart of the STATE_KEYS columns (ogbench_cube.sim_state stored them from the same info)."""
    return np.concatenate([np.asarray(info["qpos"], np.float32), np.asarray(info["qvel"], np.float32)])


@dataclass
class StateGCIDMPolicy:
    """A GC-IDM trained on the simulator state: pi(s_t, s_goal) -> the next chunk of raw actions (chunk, A)."""

    planner: torch.nn.Module
    states: np.ndarray  # (N, D) the STATE_KEYS columns of the table, for the goal row
    mean: np.ndarray
    std: np.ndarray
    chunk: int
    device: str = "cpu"

    def attach(self, episode) -> None:
        _needs(episode, "state", "gcidm_state")
        if "goal_row" not in episode.meta:  # the goal state is a recorded frame's: replay instances only
            _needs(episode, "demo_actions", "gcidm_state")
        self.episode = episode
        self.s_goal = torch.as_tensor(self.states[episode.meta["goal_row"]], dtype=torch.float32,
                                      device=self.device)[None]

    def start(self, goal_image: np.ndarray) -> None:
        pass

    @torch.no_grad()
    def __call__(self, image: np.ndarray) -> np.ndarray:
        s = torch.as_tensor(state_vector(self.episode.state()), dtype=torch.float32, device=self.device)[None]
        out = self.planner(s, self.s_goal)[0].cpu().numpy().astype(np.float64)
        return unnormalize(split_chunk(out, self.chunk), self.mean, self.std)
