import pytest
import torch

from lerobot_psg.world_model import SIZE_PRESETS, WorldModel, WorldModelConfig, load_variant


def make_model(variant="psg") -> WorldModel:
    torch.manual_seed(0)
    cfg = WorldModelConfig(**SIZE_PRESETS["tiny"], action_dim=2, frameskip=2, state_dim=2, joint_dim=2,
                           sigreg_num_proj=16, objective=load_variant(variant))
    return WorldModel(cfg).eval()


def test_encoder_accepts_frames_and_sequences_any_size_uint8_or_float():
    enc = make_model().encoder
    img = torch.randint(0, 256, (2, 3, 48, 64), dtype=torch.uint8)
    z = enc(img)
    assert z.shape == (2, enc.latent_dim)
    assert torch.allclose(enc(img.float() / 255.0), z, atol=1e-6)
    seq = enc(img.unsqueeze(1).expand(2, 4, 3, 48, 64))
    assert seq.shape == (2, 4, enc.latent_dim)
    assert torch.allclose(seq[:, 2], z, atol=1e-6)
    # Already at the training size: no resize; a 480x640 frame is resized by the encoder itself.
    assert enc.preprocess(torch.rand(1, 3, 32, 32)).shape == (1, 3, 32, 32)
    assert enc(torch.rand(1, 3, 480, 640)).shape == (1, enc.latent_dim)


def test_encoder_rejects_wrong_channel_count_with_fix():
    with pytest.raises(ValueError, match="3-channel images, got 1 channels"):
        make_model().encoder(torch.rand(2, 1, 32, 32))


def test_predictor_is_causal_bit_identical():
    model = make_model()
    # AdaLN-zero blocks are the identity at init (no mixing across time at all): make them do something first.
    with torch.no_grad():
        for block in model.predictor.blocks:
            block.modulation[1].weight.normal_(0, 0.5)
            block.modulation[1].bias.normal_(0, 0.5)
    z = torch.randn(3, 3, model.cfg.embed_dim)
    a = torch.randn(3, 3, model.cfg.action_chunk_dim)
    ref = model.predict(z, a)
    z2, a2 = z.clone(), a.clone()
    z2[:, 2] += 5.0
    a2[:, 1:] -= 3.0
    out = model.predict(z2, a2)
    assert torch.equal(out[:, 0], ref[:, 0])  # saw neither changed frame 2 nor changed actions 1..2
    assert torch.equal(model.predict(z2, a)[:, :2], ref[:, :2])
    assert not torch.allclose(out[:, 2], ref[:, 2])


def test_adaln_zero_blocks_start_as_identity():
    model = make_model()
    x = torch.randn(2, 3, model.cfg.embed_dim)
    c = torch.randn(2, 3, model.cfg.embed_dim)
    for block in model.predictor.blocks:
        assert torch.equal(block(x, c), x)


def test_rollout_uses_its_own_predictions_and_matches_teacher_forcing_on_step_one():
    model = make_model()
    z = torch.randn(2, 3, model.cfg.embed_dim)
    a = torch.randn(2, 3 + 4, model.cfg.action_chunk_dim)
    out = model.rollout(z, a)
    assert out.shape == (2, 5, model.cfg.embed_dim)
    assert torch.allclose(out[:, 0], model.predict(z, a[:, :3])[:, -1], atol=1e-6)
    window = torch.cat([z[:, 1:], out[:, :1]], dim=1)
    assert torch.allclose(out[:, 1], model.predict(window, a[:, 1:4])[:, -1], atol=1e-6)
    with pytest.raises(ValueError, match="at least 3 actions"):
        model.rollout(z, a[:, :2])


def test_gradients_reach_encoder_from_every_term():
    model = make_model("psg").train()
    imgs = torch.rand(4, 4, 3, 32, 32)
    total, terms = model.loss(imgs, torch.randn(4, 3, 4), torch.randn(4, 4, 2), torch.randn(4, 4, 2))
    for name in ("fwd", "sigreg", "static", "dynamic"):
        model.zero_grad()
        terms[name].backward(retain_graph=True)
        grad = model.encoder.vit.patch_embed.proj.weight.grad
        assert grad is not None and grad.abs().sum() > 0, name


def test_lewm_preset_has_lewm_parameter_count():
    # 18,034,478 = ViT-tiny/14 (5,501,376) + projector + predictor + pred_proj + action encoder for 2-D actions,
    # the strict-load count of a released LeWM checkpoint.
    cfg = WorldModelConfig(**SIZE_PRESETS["lewm"], action_dim=2, frameskip=5, objective=load_variant("lewm"))
    model = WorldModel(cfg)
    assert sum(p.numel() for p in model.encoder.vit.parameters()) == 5_501_376
    assert sum(p.numel() for p in model.parameters()) == 18_034_478
