import numpy as np
import pytest
import torch
from torch import nn

from lerobot_psg.world_model import SIZE_PRESETS, WorldModel, WorldModelConfig, load_variant, variant_names
from lerobot_psg.world_model.objective import dynamic_loss, forward_loss, masked_mse, world_model_loss
from lerobot_psg.world_model.sigreg import SIGReg


class Difference(nn.Module):
    """A fixed linear transition head: Delta q_hat = z_end - z_start."""

    def forward(self, z_start, z_end):
        return z_end - z_start


def test_dynamic_loss_matches_hand_computation_with_per_horizon_weighting():
    rng = np.random.default_rng(0)
    b, t, q = 2, 4, 3
    z = rng.normal(size=(b, t, q))
    joints = rng.normal(size=(b, t, q))
    dq_mean = rng.normal(size=(t - 1, q)) * 0.1
    dq_scale = rng.uniform(0.5, 2.0, size=(t - 1, q))
    got = dynamic_loss(Difference(), torch.tensor(z), torch.tensor(joints), [1, 2, 3],
                       torch.tensor(dq_mean), torch.tensor(dq_scale), None).item()
    per_h = []
    all_pairs = []
    for k in (1, 2, 3):
        errs = []
        for i in range(t - k):
            target = (joints[:, i + k] - joints[:, i] - dq_mean[k - 1]) / dq_scale[k - 1]
            pred = z[:, i + k] - z[:, i]
            errs.append(((pred - target) ** 2).mean())
        per_h.append(np.mean(errs))
        all_pairs += errs
    assert got == pytest.approx(np.mean(per_h), rel=1e-10)
    # The paper weights horizons, not pairs: the pair-weighted mean is a different number.
    assert abs(np.mean(per_h) - np.mean(all_pairs)) > 1e-3


def test_dynamic_loss_horizon_subsets():
    z = torch.randn(2, 4, 3, dtype=torch.float64)
    j = torch.randn(2, 4, 3, dtype=torch.float64)
    m, s = torch.zeros(3, 3, dtype=torch.float64), torch.ones(3, 3, dtype=torch.float64)
    endpoint = dynamic_loss(Difference(), z, j, [3], m, s, None)
    expected = (((z[:, 3] - z[:, 0]) - (j[:, 3] - j[:, 0])) ** 2).mean()
    assert torch.allclose(endpoint, expected)


def test_forward_loss_and_mask():
    latents = torch.zeros(1, 3, 2)
    pred = torch.tensor([[[1.0, 1.0], [2.0, 2.0]]])
    assert forward_loss(pred, latents, None).item() == pytest.approx(2.5)
    valid = torch.tensor([[True, True, False]])  # the last frame is padding: only the first pair counts
    assert forward_loss(pred, latents, valid).item() == pytest.approx(1.0)
    assert masked_mse(pred, torch.zeros_like(pred), torch.tensor([[False, True]])).item() == pytest.approx(4.0)


def tiny_config(variant="psg", **kw) -> WorldModelConfig:
    return WorldModelConfig(**SIZE_PRESETS["tiny"], action_dim=2, frameskip=2, state_dim=3, joint_dim=2,
                            sigreg_num_proj=32, objective=load_variant(variant), **kw)


def batch(cfg, b=4):
    g = torch.Generator().manual_seed(0)
    return dict(images=torch.rand(b, 4, 3, 20, 28, generator=g),
                actions=torch.randn(b, 3, cfg.action_chunk_dim, generator=g),
                state=torch.randn(b, 4, cfg.state_dim, generator=g),
                joints=torch.randn(b, 4, cfg.joint_dim, generator=g))


EXPECTED_TERMS = {
    "psg": {"static", "dynamic"}, "lewm": set(), "action_idm": {"idm"}, "no_state": {"dynamic"},
    "no_transition": {"static"}, "adjacent": {"static", "dynamic"}, "endpoint": {"static", "dynamic"},
}


def test_every_variant_has_a_preset_file():
    assert set(variant_names()) == set(EXPECTED_TERMS)
    assert load_variant("adjacent").horizons == [1]
    assert load_variant("endpoint").horizons == [3]
    assert load_variant("endpoint", num_frames=6).horizons == [5]
    assert load_variant("psg").horizons == [1, 2, 3]
    with pytest.raises(ValueError, match="Choose one of"):
        load_variant("nope")


@pytest.mark.parametrize("variant", sorted(EXPECTED_TERMS))
def test_variant_switches_exactly_its_terms(variant):
    torch.manual_seed(0)
    cfg = tiny_config(variant)
    model = WorldModel(cfg)
    data = batch(cfg)
    torch.manual_seed(1)
    total, terms = model.loss(**data)
    on = {k for k in ("static", "dynamic", "idm") if terms[k] is not None}
    assert on == EXPECTED_TERMS[variant]
    expected = terms["fwd"] + 0.09 * terms["sigreg"] + 0.1 * sum(terms[k] for k in on)
    assert torch.allclose(total, expected)
    # Heads exist only for the terms a variant trains; the deployed encoder is identical in size for all.
    assert (model.state_head is not None) == ("static" in on)
    assert (model.transition_head is not None) == ("dynamic" in on)
    assert (model.idm_head is not None) == ("idm" in on)
    n_encoder = sum(p.numel() for p in model.encoder.parameters())
    assert n_encoder == sum(p.numel() for p in WorldModel(tiny_config("lewm")).encoder.parameters())


def test_world_model_loss_uses_the_weights_of_the_objective():
    cfg = tiny_config("psg")
    cfg.objective.sigreg_weight, cfg.objective.grounding_weight = 0.5, 2.0
    model = WorldModel(cfg)
    latents = model.encode(batch(cfg)["images"])
    pred = model.predict(latents[:, :-1], batch(cfg)["actions"])
    d = batch(cfg)
    total, t = world_model_loss(cfg.objective, latents, pred, SIGReg(16), actions=d["actions"], state=d["state"],
                                joints=d["joints"], state_head=model.state_head,
                                transition_head=model.transition_head, dq_mean=model.dq_mean,
                                dq_scale=model.dq_scale)
    assert torch.allclose(total, t["fwd"] + 0.5 * t["sigreg"] + 2.0 * (t["static"] + t["dynamic"]))


def test_horizon_outside_the_window_is_refused():
    cfg = tiny_config("psg")
    cfg.objective.horizons = [4]
    with pytest.raises(ValueError, match="outside 1..3"):
        WorldModel(cfg)
