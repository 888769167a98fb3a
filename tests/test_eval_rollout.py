"""Open-loop rollout error: exactly zero for a predictor that is exactly right; the action layout is training's."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_psg.evaluation.action_chunks import action_chunks, normalize, unnormalize
from lerobot_psg.evaluation.rollout import (predicted_latents, prepare_segments, rollout_mse, segment_starts,
                                            state_readout)
from lerobot_psg.world_model import SIZE_PRESETS, WorldModel, WorldModelConfig

FRAMESKIP, CONTEXT, DIM, ACT = 2, 3, 4, 3


def linear_env(seed=0):
    """Integer dynamics (a permutation plus integer action gains): every float64 operation is exact, so 'exactly
    right' can be checked as exactly zero rather than up to round-off."""
    g = torch.Generator().manual_seed(seed)
    m = torch.eye(DIM, dtype=torch.float64)[torch.randperm(DIM, generator=g)]
    n = torch.randint(-2, 3, (DIM, ACT), generator=g).double()
    return m, n


def env_step(x, a, m, n):
    return x @ m.T + a @ n.T


def simulate(episodes=5, length=40, seed=0):
    """Per-frame state x_t (the 'latent') and action a_t of a linear system, episode after episode."""
    m, n = linear_env(seed)
    g = torch.Generator().manual_seed(seed + 1)
    xs, acts, eps = [], [], []
    for e in range(episodes):
        x = torch.randint(-5, 6, (DIM,), generator=g).double()
        for _ in range(length):
            a = torch.randint(-1, 2, (ACT,), generator=g).double()
            xs.append(x)
            acts.append(a)
            eps.append(e)
            x = env_step(x, a, m, n)
    return torch.stack(xs), torch.stack(acts), np.array(eps)


class ExactPredictor:
    """Knows the true dynamics: one model step = FRAMESKIP env steps on the chunk's actions, in order."""

    cfg = SimpleNamespace(context_frames=CONTEXT)
    rollout = WorldModel.rollout  # the real autoregressive loop under test

    def __init__(self, m, n):
        self.m, self.n = m, n

    def predict(self, latents, actions):
        x = latents
        for j in range(FRAMESKIP):
            x = env_step(x, actions[..., j * ACT:(j + 1) * ACT], self.m, self.n)
        return x


def test_rollout_error_is_exactly_zero_for_the_true_dynamics():
    x, a, episode = simulate()
    m, n = linear_env()
    horizon = 6
    starts, frames, chunks = prepare_segments(episode, a.numpy(), CONTEXT, horizon, FRAMESKIP, 32, seed=0)
    latents = x[frames]
    mse = rollout_mse(ExactPredictor(m, n), latents, torch.as_tensor(chunks), CONTEXT)
    assert mse.shape == (horizon,)
    assert torch.count_nonzero(mse) == 0
    # Negative control: slightly wrong dynamics give an error that grows with the horizon.
    wrong = rollout_mse(ExactPredictor(m * 1.1, n), latents, torch.as_tensor(chunks), CONTEXT)
    assert (wrong > 0).all() and wrong[-1] > wrong[0]


def test_segments_stay_inside_one_episode_and_are_seeded():
    episode = np.repeat(np.arange(4), [10, 3, 25, 12])
    span = 8
    starts = segment_starts(episode, span, 100, seed=0)
    assert (episode[starts] == episode[starts + span]).all()
    assert len(set(starts.tolist())) == len(starts)
    assert segment_starts(episode, span, 5, seed=3).tolist() == segment_starts(episode, span, 5, seed=3).tolist()


def test_action_chunks_match_the_pretraining_stage_layout():
    """Same (B, C, f*A) tensor that PSGWorldModelPolicy._tensors feeds the model from a lerobot-train batch."""
    from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy

    c, f, a_dim, start = 3, 4, 2, 5
    per_frame = np.arange(60 * a_dim, dtype=np.float64).reshape(60, a_dim)
    batch = {
        "observation.images.top": torch.zeros(1, c + 1, 3, 8, 8),
        "observation.state": torch.zeros(1, c + 1, 2),
        "action": torch.as_tensor(per_frame[start:start + c * f])[None],  # action_delta_indices = 0..C*f-1
    }
    cfg = SimpleNamespace(camera_key="observation.images.top", num_frames=c + 1, frameskip=f,
                          state_keys=["observation.state"], joint_indices=None)
    expected = PSGWorldModelPolicy._tensors(SimpleNamespace(config=cfg, _preloaded=None), batch)["actions"][0].numpy()
    np.testing.assert_array_equal(action_chunks(per_frame, np.array([start]), c, f)[0], expected)


def test_normalization_round_trips_like_lerobot_mean_std():
    x = np.random.default_rng(0).normal(size=(10, 3))
    mean, std = x.mean(0), x.std(0)
    np.testing.assert_allclose(unnormalize(normalize(x, mean, std), mean, std), x)
    np.testing.assert_allclose(normalize(x, mean, std).mean(0), 0, atol=1e-12)


def test_rollout_of_a_real_world_model_has_one_error_per_horizon():
    cfg = WorldModelConfig(**SIZE_PRESETS["tiny"], action_dim=2, frameskip=2, state_dim=2, joint_dim=2,
                           sigreg_num_proj=8)
    model = WorldModel(cfg).eval()
    latents = torch.randn(4, CONTEXT + 5, cfg.embed_dim)
    actions = torch.randn(4, CONTEXT + 4, cfg.action_chunk_dim)
    mse = rollout_mse(model, latents, actions, CONTEXT)
    assert mse.shape == (5,) and torch.isfinite(mse).all()


def test_state_readout_reads_the_state_back_from_a_rollout_in_state_units():
    """An exact predictor gives the encoder's own readout at every horizon; one that forgets the actions (it repeats
    the last observed latent) reads the state worse, and worse further out."""
    x, a, episode = simulate(episodes=10, length=40)
    m, n = linear_env()
    horizon = 4
    starts, frames, chunks = prepare_segments(episode, a.numpy(), CONTEXT, horizon, FRAMESKIP, 120, seed=0)
    latents = x[frames]
    truth = (x.numpy() @ np.array([[1.0, 0.0], [0.5, -1.0], [0.0, 2.0], [1.0, 1.0]]))[frames]  # a linear "state"
    seg_episode = episode[starts]
    fit = np.unique(seg_episode)[::2]
    exact = predicted_latents(ExactPredictor(m, n), latents, torch.as_tensor(chunks), CONTEXT).numpy()
    res = state_readout(latents.numpy(), exact, truth, frames, seg_episode, fit)
    assert len(res["predicted"]) == horizon and res["scored_segments"] == int((~np.isin(seg_episode, fit)).sum())
    np.testing.assert_allclose(res["predicted"], res["encoded"], atol=1e-9)
    assert min(res["encoded"]) > 0.999
    stale = latents[:, CONTEXT - 1:CONTEXT].expand(-1, horizon, -1).numpy()
    forgot = state_readout(latents.numpy(), stale, truth, frames, seg_episode, fit)
    assert max(np.array(res["predicted"]) - np.array(forgot["predicted"])) > 0.05
    assert forgot["predicted"][-1] < forgot["predicted"][0]
    with pytest.raises(ValueError, match="both in and out"):
        state_readout(latents.numpy(), exact, truth, frames, seg_episode, np.unique(seg_episode))
