"""psg_jepa policy in-process: chunk shapes and the action queue, frame history, encoder loading (local folder and
offline Hub cache), freezing and parameter groups, save/load, and the errors for input that does not fit."""

import json
import shutil
from types import SimpleNamespace

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.optim.optimizers import AdamWConfig
from safetensors.torch import load_file

from lerobot_psg.errors import PSGConfigError
from lerobot_psg.policy.configuration_psg_jepa import EncoderSpec, HeadSpec, PSGJEPAConfig, ReadoutSpec, TaskSpec
from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy
from lerobot_psg.policy.processor_psg_jepa import make_psg_jepa_pre_post_processors
from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy

CAM = "observation.images.top"
H, W, S, A = 24, 32, 2, 2


def features(cameras=(CAM,), channels=3, state=True):
    inputs = {cam: PolicyFeature(type=FeatureType.VISUAL, shape=(channels, H, W)) for cam in cameras}
    if state:
        inputs["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(S,))
    return inputs, {"action": PolicyFeature(type=FeatureType.ACTION, shape=(A,))}


def make_config(**kwargs) -> PSGJEPAConfig:
    cameras = kwargs.pop("cameras", (CAM,))
    channels = kwargs.pop("channels", 3)
    state = kwargs.pop("state", True)
    inputs, outputs = features(cameras, channels, state)
    kwargs.setdefault("model_size", "tiny")
    kwargs.setdefault("head", HeadSpec(hidden_dim=64))
    return PSGJEPAConfig(input_features=inputs, output_features=outputs, device="cpu", **kwargs)


@pytest.fixture(scope="module")
def encoder_ckpt(tmp_path_factory):
    """A pretraining-stage checkpoint laid out as lerobot-train writes it (`<out>/pretrained_model/`), with
    non-default BatchNorm statistics so that 'loaded' cannot be confused with 'freshly initialized'."""
    inputs, outputs = features()
    inputs["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(S,))
    cfg = PSGWorldModelConfig(model_size="tiny", frameskip=3, sigreg_num_proj=16, input_features=inputs,
                              output_features=outputs, device="cpu")
    wm = PSGWorldModelPolicy(cfg)
    bn = wm.model.encoder.projector.net[1]
    bn.running_mean.uniform_(-1, 1)
    bn.running_var.uniform_(0.5, 2)
    out = tmp_path_factory.mktemp("wm") / "run"
    wm.save_pretrained(out / "pretrained_model")
    return out


def frames(batch=2, h=H, w=W, value=None):
    x = torch.rand(batch, 3, h, w) if value is None else torch.full((batch, 3, h, w), value)
    return {CAM: x, "observation.state": torch.randn(batch, S)}


def train_batch(batch=3, chunk=8):
    return {CAM: torch.rand(batch, 2, 3, H, W), "observation.state": torch.randn(batch, 2, S),
            "action": torch.randn(batch, chunk, A), "action_is_pad": torch.zeros(batch, chunk, dtype=torch.bool)}


# --- chunks, queue, frame history ----------------------------------------------------------------------------
def test_predict_action_chunk_shape_and_loss():
    policy = PSGJEPAPolicy(make_config(chunk_size=8, n_action_steps=8))
    assert policy.predict_action_chunk(frames(batch=3)).shape == (3, 8, A)
    batch = train_batch(chunk=8)
    loss, logs = policy.forward(batch)
    assert loss.ndim == 0 and set(logs) == {"l1_loss"} and isinstance(logs["l1_loss"], float)
    # Padded steps carry no target: changing them leaves the loss unchanged.
    batch["action_is_pad"][:, 5:] = True
    loss_a, _ = policy.forward(batch)
    batch["action"][:, 5:] += 100.0
    loss_b, _ = policy.forward(batch)
    assert torch.allclose(loss_a, loss_b)


def test_select_action_queue_queries_every_n_action_steps():
    policy = PSGJEPAPolicy(make_config(chunk_size=8, n_action_steps=5))
    chunks = []
    real_decode = policy.model.decode_with_estimate

    def spy(*args, **kwargs):
        out = real_decode(*args, **kwargs)
        chunks.append(out[0])
        return out

    policy.model.decode_with_estimate = spy
    obs = frames()
    actions = [policy.select_action(obs) for _ in range(12)]
    assert len(chunks) == 3  # steps 0, 5, 10
    assert all(a.shape == (2, A) for a in actions)
    for i, a in enumerate(actions):
        assert torch.equal(a, chunks[i // 5][:, i % 5])  # chunk executed in order, the rest dropped
    policy.reset()
    policy.select_action(obs)
    assert len(chunks) == 4  # reset empties the queue


def test_select_action_pairs_current_frame_with_the_one_frame_gap_steps_back():
    policy = PSGJEPAPolicy(make_config(frame_gap=2, chunk_size=1, n_action_steps=1))
    seen = []
    real_encode = policy.model.encode
    policy.model.encode = lambda images, *a, **k: (seen.append(images[0].clone()), real_encode(images, *a, **k))[1]
    for t in range(5):
        policy.select_action(frames(value=float(t) / 10))
    earlier = [float(x[0, 0, 0, 0, 0]) * 10 for x in seen]
    current = [float(x[0, 1, 0, 0, 0]) * 10 for x in seen]
    assert current == pytest.approx([0, 1, 2, 3, 4])
    # At the episode start the earlier frame is the first one, as in the dataset's padded windows.
    assert earlier == pytest.approx([0, 0, 0, 1, 2])


def test_any_input_resolution_runs():
    """A policy trained on 24x32 frames runs on the stock ALOHA env's 480x640 (resized to 24x32 first)."""
    policy = PSGJEPAPolicy(make_config())
    assert policy.select_action(frames(batch=1, h=480, w=640)).shape == (1, A)


def test_larger_frames_are_area_averaged_to_the_training_size_before_the_encoder():
    """A 4x larger frame (the stock renderer's size for the demos' frames) reaches the encoder and the thumbnail as
    its area average at the training size: the same chunk as that average fed directly; without the option it
    reaches the encoder as it is."""
    torch.manual_seed(0)
    policy = PSGJEPAPolicy(make_config(readout=ReadoutSpec(type="cls_pixels", thumbnail_size=4), chunk_size=1,
                                       n_action_steps=1)).eval()
    large = frames(batch=1, h=4 * H, w=4 * W)
    small = {**large, CAM: torch.nn.functional.interpolate(large[CAM], size=(H, W), mode="area")}
    seen = []
    real_encode = policy.model.encode
    policy.model.encode = lambda images, *a, **k: (seen.append(images[0].shape[-2:]), real_encode(images, *a, **k))[1]
    with torch.no_grad():
        from_large, from_small = policy.predict_action_chunk(large), policy.predict_action_chunk(small)
    assert seen == [(H, W), (H, W)]
    torch.testing.assert_close(from_large, from_small)
    policy.config.match_training_frame_size = False
    with torch.no_grad():
        as_it_is = policy.predict_action_chunk(large)
    assert seen[-1] == (4 * H, 4 * W) and not torch.allclose(as_it_is, from_small)


def test_two_cameras_share_one_encoder():
    cams = (CAM, "observation.images.wrist")
    policy = PSGJEPAPolicy(make_config(cameras=cams))
    obs = {CAM: torch.rand(2, 3, H, W), cams[1]: torch.rand(2, 3, 12, 16), "observation.state": torch.randn(2, S)}
    assert policy.predict_action_chunk(obs).shape == (2, 8, A)
    latent = policy.model.encoder.latent_dim
    assert policy.model.head.input[0].normalized_shape == (2 * 2 * latent + policy.config.head.proprio_hidden_dim,)


def test_task_conditioning():
    policy = PSGJEPAPolicy(make_config(task=TaskSpec(condition=True, names=["pick", "place"])))
    obs = {**frames(), "task": ["pick", "place"]}
    a, b = policy.predict_action_chunk(obs)
    obs["task"] = ["pick", "pick"]
    assert not torch.equal(policy.predict_action_chunk(obs)[1], b)
    with pytest.raises(ValueError, match=r"'stack'\] were not in the training data; known tasks"):
        policy.predict_action_chunk({**frames(), "task": ["stack", "pick"]})


# --- encoder loading -----------------------------------------------------------------------------------------
def assert_encoder_equals_checkpoint(policy, ckpt_dir):
    saved = load_file(ckpt_dir / "model.safetensors")
    state = policy.model.encoder.state_dict()
    assert {f"model.encoder.{k}" for k in state} == {k for k in saved if k.startswith("model.encoder.")}
    for k, v in state.items():
        assert torch.equal(v, saved[f"model.encoder.{k}"]), k


def test_encoder_weights_equal_the_checkpoint_and_geometry_is_read_from_it(encoder_ckpt):
    config = make_config(encoder_path=str(encoder_ckpt), model_size="lewm")  # model_size ignored with a checkpoint
    assert config.frame_gap == 3  # the world model's frameskip
    policy = PSGJEPAPolicy(config)
    assert_encoder_equals_checkpoint(policy, encoder_ckpt / "pretrained_model")
    assert (config.encoder.image_size, config.encoder.embed_dim, config.encoder.camera) == (32, 32, CAM)
    assert PSGJEPAPolicy(make_config(frame_gap=1, encoder_path=str(encoder_ckpt))).config.frame_gap == 1


def test_fresh_encoder_without_encoder_path():
    config = make_config(model_size="tiny")
    assert config.frame_gap == 5 and config.encoder.embed_dim == 32
    policy = PSGJEPAPolicy(config)
    assert policy.get_optim_params()[1]["lr"] == config.optimizer_lr  # a fresh encoder learns at full rate


def test_hub_repo_id_from_the_offline_cache_layout(encoder_ckpt, tmp_path, monkeypatch):
    cache = tmp_path / "hub"
    commit = "89abcdef0123456789abcdef0123456789abcdef"
    repo = cache / "models--psg--world-model-tiny"
    shutil.copytree(encoder_ckpt / "pretrained_model", repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    import huggingface_hub.constants as hc

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(hc, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(hc, "HF_HUB_OFFLINE", True)
    policy = PSGJEPAPolicy(make_config(encoder_path="psg/world-model-tiny"))
    assert policy.config.frame_gap == 3
    assert_encoder_equals_checkpoint(policy, encoder_ckpt / "pretrained_model")

    # A whole policy checkpoint as a Hub repo: loads from the cache, and never reopens encoder_path.
    policy_commit = "0123456789abcdef0123456789abcdef01234567"
    policy_repo = cache / "models--psg--jepa-tiny"
    policy.save_pretrained(policy_repo / "snapshots" / policy_commit)
    (policy_repo / "refs").mkdir()
    (policy_repo / "refs" / "main").write_text(policy_commit)
    shutil.rmtree(repo)  # the encoder repo is gone from the cache
    reloaded = PSGJEPAPolicy.from_pretrained("psg/jepa-tiny")
    obs = frames()
    assert torch.equal(reloaded.predict_action_chunk(obs), policy.predict_action_chunk(obs))


def test_save_load_round_trip_without_the_encoder_checkpoint(encoder_ckpt, tmp_path):
    src = tmp_path / "wm"
    shutil.copytree(encoder_ckpt, src)
    policy = PSGJEPAPolicy(make_config(encoder_path=str(src), chunk_size=6, n_action_steps=3))
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.01 * torch.randn_like(p))  # as after training: differs from both init and encoder checkpoint
    policy.save_pretrained(tmp_path / "policy")
    shutil.rmtree(src)  # reloading must not need it (eval on another machine, offline)
    reloaded = PSGJEPAPolicy.from_pretrained(tmp_path / "policy")
    assert not reloaded.training
    for (k, v), (k2, v2) in zip(policy.state_dict().items(), reloaded.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2), k
    assert (reloaded.config.chunk_size, reloaded.config.n_action_steps, reloaded.config.frame_gap) == (6, 3, 3)
    obs = frames()
    assert torch.equal(policy.predict_action_chunk(obs), reloaded.predict_action_chunk(obs))


def test_a_checkpoint_with_the_flat_encoder_geometry_loads(encoder_ckpt, tmp_path):
    """config.json files written before the nested `encoder` spec hold the geometry as flat keys (embed_dim, ...,
    encoder_camera); they load into `encoder`, and a checkpoint saved now has them there only."""
    policy = PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt)))
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["encoder"]["camera"] == CAM and "embed_dim" not in saved and "encoder_camera" not in saved
    spec = saved.pop("encoder")
    saved.update({k: v for k, v in spec.items() if k != "camera"}, encoder_camera=spec["camera"])
    (tmp_path / "config.json").write_text(json.dumps(saved))
    reloaded = PSGJEPAPolicy.from_pretrained(tmp_path)
    assert reloaded.config.encoder == policy.config.encoder
    obs = frames()
    assert torch.equal(reloaded.predict_action_chunk(obs), policy.predict_action_chunk(obs))


def test_a_checkpoint_with_the_flat_readout_head_and_task_settings_loads(tmp_path):
    """config.json files written before `readout`, `head` and `task` were nested specs hold their values as flat keys
    (visual_readout, ..., head_hidden_dim, ..., condition_on_task, task_names, task_embed_dim); they load into the
    specs, a checkpoint saved now has them there only, and a value given in the new spelling on top of such a file
    wins over its flat key (as `--policy.path=<old checkpoint> --policy.head.dropout=...` gives it)."""
    config = make_config(readout=ReadoutSpec(type="patches", queries=3, value_dim=4),
                         head=HeadSpec(hidden_dim=48, num_blocks=2, dropout=0.1, proprio_hidden_dim=32),
                         task=TaskSpec(condition=True, names=["pick", "place"], embed_dim=8))
    policy = PSGJEPAPolicy(config).eval()
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["readout"] == {"type": "patches", "queries": 3, "value_dim": 4, "thumbnail_size": 32}
    assert saved["head"] == {"hidden_dim": 48, "num_blocks": 2, "dropout": 0.1, "proprio_hidden_dim": 32,
                             "normalize_visual": False}
    assert saved["task"] == {"condition": True, "names": ["pick", "place"], "embed_dim": 8}
    assert not {"visual_readout", "thumbnail_size", "head_hidden_dim", "condition_on_task", "task_names"} & set(saved)
    for group in ("readout", "head", "task"):
        del saved[group]
    saved.update(visual_readout="patches", readout_queries=3, readout_value_dim=4, thumbnail_size=32,
                 head_hidden_dim=48, head_num_blocks=2, head_dropout=0.1, proprio_hidden_dim=32,
                 condition_on_task=True, task_names=["pick", "place"], task_embed_dim=8)
    (tmp_path / "config.json").write_text(json.dumps(saved))
    reloaded = PSGJEPAPolicy.from_pretrained(tmp_path)
    assert (reloaded.config.readout, reloaded.config.head, reloaded.config.task) == \
        (config.readout, config.head, config.task)
    assert reloaded.config.visual_readout is reloaded.config.head_hidden_dim is reloaded.config.task_names is None
    obs = {**frames(), "task": ["pick", "place"]}
    assert torch.equal(reloaded.predict_action_chunk(obs), policy.predict_action_chunk(obs))
    overridden = PSGJEPAConfig.from_pretrained(tmp_path, cli_overrides=["--head.dropout=0.2", "--head_num_blocks=3"])
    assert (overridden.head.dropout, overridden.head.num_blocks, overridden.head.hidden_dim) == (0.2, 3, 48)


def test_reload_refuses_weights_that_do_not_fit(tmp_path):
    PSGJEPAPolicy(make_config(head=HeadSpec(hidden_dim=64))).save_pretrained(tmp_path / "a")
    config = PSGJEPAConfig.from_pretrained(tmp_path / "a")
    config.head.num_blocks = 2  # weights of 4 blocks, config of 2
    with pytest.raises(ValueError, match="does not fit this psg_jepa config"):
        PSGJEPAPolicy.from_pretrained(tmp_path / "a", config=config)


def test_a_new_encoder_path_on_a_policy_checkpoint_is_refused(encoder_ckpt, tmp_path):
    """lerobot-train --policy.path=<psg_jepa ckpt> --policy.encoder_path=<other> would keep the checkpoint's
    encoder without a word; the same path (spelled differently) is fine."""
    PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt))).save_pretrained(tmp_path / "policy")
    other = tmp_path / "other_wm"
    shutil.copytree(encoder_ckpt, other)
    config = PSGJEPAConfig.from_pretrained(tmp_path / "policy")
    config.encoder_path = str(other)
    with pytest.raises(PSGConfigError, match="cannot replace the encoder.*--policy.type=psg_jepa"):
        PSGJEPAPolicy.from_pretrained(tmp_path / "policy", config=config)
    config.encoder_path = str(encoder_ckpt / ".." / encoder_ckpt.name)
    PSGJEPAPolicy.from_pretrained(tmp_path / "policy", config=config)


# --- freezing and parameter groups ---------------------------------------------------------------------------
def test_frozen_encoder_gets_no_gradient_and_keeps_its_statistics(encoder_ckpt):
    policy = PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), freeze_encoder=True))
    policy.train()
    assert not policy.model.encoder.training and policy.model.head.training
    bn = policy.model.encoder.projector.net[1]
    stats = bn.running_mean.clone()
    loss, _ = policy.forward(train_batch())
    loss.backward()
    assert all(p.grad is None for p in policy.model.encoder.parameters())
    assert all(p.grad is not None for p in policy.model.head.parameters())
    assert torch.equal(bn.running_mean, stats)
    groups = policy.get_optim_params()
    assert len(groups) == 1
    encoder_ids = {id(p) for p in policy.model.encoder.parameters()}
    assert not encoder_ids & {id(p) for p in groups[0]["params"]}


def test_unfrozen_encoder_trains_in_its_own_group_at_encoder_lr(encoder_ckpt):
    policy = PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), encoder_lr=1e-5, optimizer_lr=1e-3))
    groups = policy.get_optim_params()
    assert len(groups) == 2
    assert {id(p) for p in groups[1]["params"]} == {id(p) for p in policy.model.encoder.parameters()}
    assert sum(len(g["params"]) for g in groups) == len(list(policy.parameters()))
    optimizer = policy.config.get_optimizer_preset().build(groups)
    assert [g["lr"] for g in optimizer.param_groups] == [1e-3, 1e-5]
    assert optimizer.defaults["fused"] is True  # the fused AdamW kernel (presets.FusedAdamWConfig)
    loss, _ = policy.forward(train_batch())
    loss.backward()
    assert all(p.grad is not None for p in policy.model.encoder.vit.parameters() if p.requires_grad)
    # Default for a pretrained encoder: a tenth of the head's rate.
    default = PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), optimizer_lr=1e-3))
    assert default.get_optim_params()[1]["lr"] == pytest.approx(1e-4)
    assert isinstance(default.config.get_optimizer_preset(), AdamWConfig)


def test_fine_tuning_keeps_the_pretrained_batchnorm_statistics(encoder_ckpt):
    """In train mode BatchNorm would normalize by each batch's moments: the latents would move at the first step
    and differ from those at eval. Fine-tuning keeps the pretrained running statistics; the weights still train."""
    policy = PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), freeze_encoder=False))
    policy.train()
    bn = policy.model.encoder.projector.net[1]
    assert policy.model.encoder.vit.training and not bn.training
    stats = bn.running_mean.clone()
    images = [torch.rand(4, 2, 3, H, W)]
    with torch.no_grad():
        train_latents = policy.model.encode(images)
        policy.eval()
        eval_latents = policy.model.encode(images)
        policy.train()
    torch.testing.assert_close(train_latents, eval_latents)
    loss, _ = policy.forward(train_batch())
    loss.backward()
    assert torch.equal(bn.running_mean, stats)
    assert bn.weight.grad is not None


def test_random_shift_moves_each_sample_by_whole_pixels_and_only_in_training():
    from lerobot_psg.policy.modeling_psg_jepa import random_shift

    torch.manual_seed(0)
    frames = torch.rand(16, 2, 3, 12, 14)
    shifted = random_shift(frames, 3)
    assert shifted.shape == frames.shape
    assert not torch.equal(shifted, frames)
    for b in range(16):  # the interior of each sample is the original moved by one (dy, dx) for both frames
        found = [(dy, dx) for dy in range(-3, 4) for dx in range(-3, 4)
                 if torch.equal(shifted[b, :, :, 3:-3, 3:-3], frames[b, :, :, 3 + dy:12 - 3 + dy, 3 + dx:14 - 3 + dx])]
        assert len(found) >= 1
    policy = PSGJEPAPolicy(make_config(random_shift=4))
    batch = {CAM: torch.rand(2, 3, H, W), "observation.state": torch.randn(2, S)}
    policy.eval()
    torch.testing.assert_close(policy.predict_action_chunk(batch), policy.predict_action_chunk(batch))
    with pytest.raises(PSGConfigError, match="random_shift"):
        make_config(random_shift=-1)


def test_running_standardizer_z_scores_by_every_training_sample_seen():
    """Batches merged one at a time give the moments of all of them at once; outside training they stay fixed; a
    dimension that never moves is scaled by the floor, not blown up."""
    from lerobot_psg.policy.head import RunningStandardizer

    torch.manual_seed(0)
    data = torch.cat([torch.randn(300, 3) * torch.tensor([5.0, 0.1, 1.0]) + torch.tensor([2.0, -1.0, 0.0]),
                      torch.full((300, 1), 0.7)], dim=1)
    norm = RunningStandardizer(4, min_std=0.01)
    x = torch.randn(5, 4)
    assert torch.equal(norm.eval()(x), x)  # nothing seen yet: passes through
    norm.train()
    for chunk in data.split([64, 64, 100, 72]):
        norm(chunk)
    torch.testing.assert_close(norm.mean, data.mean(0))
    torch.testing.assert_close(norm.std[:3], data[:, :3].std(0, unbiased=False))
    assert norm.std[3] == 0.01 and norm.count == 300
    norm.eval()
    out = norm(data)
    torch.testing.assert_close(out[:, :3].std(0, unbiased=False), torch.ones(3))
    torch.testing.assert_close(out[:, 3], torch.zeros(300), atol=1e-4, rtol=0)
    assert norm.count == 300  # eval does not update


def test_normalize_visual_standardizes_the_heads_visual_input_and_the_checkpoint_carries_it(tmp_path):
    policy = PSGJEPAPolicy(make_config(head=HeadSpec(hidden_dim=64, normalize_visual=True)))
    assert PSGJEPAPolicy(make_config()).model.visual_norm is None  # off by default
    norm = policy.model.visual_norm
    assert norm.mean.shape == (policy.model.head.input[0].normalized_shape[0] - policy.config.head.proprio_hidden_dim,)
    policy.train()
    torch.manual_seed(0)
    policy.forward(train_batch(batch=4))
    assert norm.count == 4 and norm.mean.abs().sum() > 0
    policy.eval()
    obs = frames()
    before = policy.predict_action_chunk(obs)
    assert norm.count == 4  # select_action / predict do not move the statistics
    policy.save_pretrained(tmp_path)
    reloaded = PSGJEPAPolicy.from_pretrained(tmp_path).eval()
    assert torch.equal(reloaded.model.visual_norm.mean, norm.mean) and reloaded.model.visual_norm.count == 4
    assert torch.equal(reloaded.predict_action_chunk(obs), before)
    with pytest.raises(ValueError, match="normalize_visual"):
        PSGJEPAPolicy(make_config(head=HeadSpec(normalize_visual=True), camera_keys=[]))


# --- processors ----------------------------------------------------------------------------------------------
def test_processors_pass_images_through_and_normalize_state_and_action():
    config = make_config()
    stats = {CAM: {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.1)},
             "observation.state": {"mean": torch.tensor([1.0, 2.0]), "std": torch.tensor([2.0, 2.0])},
             "action": {"mean": torch.tensor([1.0, -1.0]), "std": torch.tensor([0.5, 0.5])}}
    pre, post = make_psg_jepa_pre_post_processors(config, dataset_stats=stats)
    obs = {CAM: torch.rand(3, H, W), "observation.state": torch.tensor([3.0, 2.0])}
    out = pre(dict(obs))
    assert torch.equal(out[CAM][0], obs[CAM])  # the encoder normalizes images itself
    assert torch.allclose(out["observation.state"], torch.tensor([[1.0, 0.0]]))
    assert torch.allclose(post(torch.zeros(1, A)), torch.tensor([[1.0, -1.0]]))


# --- bad input -----------------------------------------------------------------------------------------------
def test_error_encoder_channels_do_not_fit(encoder_ckpt):
    with pytest.raises(ValueError, match=r"pretrained on 3-channel images .* have 1 channels.*--policy.camera_keys"):
        PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), channels=1))


def test_error_encoder_camera_not_among_the_policy_cameras(encoder_ckpt):
    wrist = "observation.images.wrist"
    with pytest.raises(ValueError, match=r"pretrained on camera 'observation.images.top'.*allow_encoder_camera_mism"):
        PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), cameras=(wrist,)))
    policy = PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), cameras=(wrist,),
                                       allow_encoder_camera_mismatch=True))
    assert policy.config.encoder.camera == CAM


def test_error_latent_size_does_not_fit(encoder_ckpt):
    with pytest.raises(ValueError, match=r"--policy.encoder.embed_dim=64 \(the latent size .* has embed_dim=32. Drop"):
        PSGJEPAPolicy(make_config(encoder_path=str(encoder_ckpt), encoder=EncoderSpec(embed_dim=64)))


def test_error_not_a_world_model_checkpoint(tmp_path):
    PSGJEPAPolicy(make_config()).save_pretrained(tmp_path / "policy")
    with pytest.raises(PSGConfigError, match="'psg_jepa' checkpoint, not a psg_world_model"):
        make_config(encoder_path=str(tmp_path / "policy"))


def test_error_dataset_lacks_a_declared_feature():
    with pytest.raises(ValueError, match=r"needs 'observation.state'.*--policy.use_proprio=false"):
        PSGJEPAPolicy(make_config(state=False))
    assert PSGJEPAPolicy(make_config(state=False, use_proprio=False)).model.proprio_projector is None
    with pytest.raises(ValueError, match=r"\['observation.images.wrist'\] of --policy.camera_keys are not in"):
        PSGJEPAPolicy(make_config(camera_keys=["observation.images.wrist"]))
    # A config from an earlier run (input_features fixed) meeting a dataset without its camera.
    meta = SimpleNamespace(repo_id="local/other", features={"observation.images.front": {}, "observation.state": {},
                                                            "action": {}}, tasks=None)
    with pytest.raises(ValueError, match=r"lacks feature\(s\) \['observation.images.top'\]"):
        PSGJEPAPolicy(make_config(), dataset_meta=meta)


def test_error_missing_camera_at_eval():
    policy = PSGJEPAPolicy(make_config())
    obs = {"observation.images.front": torch.rand(1, 3, H, W), "observation.state": torch.randn(1, S)}
    with pytest.raises(ValueError, match=r"\['observation.images.top'\] that this policy was trained on are missing"
                                         r".*--rename_map"):
        policy.select_action(obs)
    with pytest.raises(ValueError, match="has no such key"):
        policy.select_action({CAM: torch.rand(1, 3, H, W)})


def test_error_encoder_path_that_cannot_be_opened(tmp_path):
    with pytest.raises(PSGConfigError, match=r"cannot open --policy.encoder_path=psg/not-in-cache.*HF cache"):
        make_config(encoder_path="psg/not-in-cache")
    with pytest.raises(PSGConfigError, match="holds no config.json"):
        make_config(encoder_path=str(tmp_path))


@pytest.mark.parametrize("variant", ["lewm", "action_idm"])
def test_baseline_world_model_checkpoints_load_the_same_way(variant, tmp_path):
    inputs, outputs = features()
    cfg = PSGWorldModelConfig(variant=variant, model_size="tiny", frameskip=2, sigreg_num_proj=16,
                              input_features=inputs, output_features=outputs, device="cpu")
    PSGWorldModelPolicy(cfg).save_pretrained(tmp_path / "pretrained_model")
    policy = PSGJEPAPolicy(make_config(encoder_path=str(tmp_path)))
    assert_encoder_equals_checkpoint(policy, tmp_path / "pretrained_model")
    assert policy.config.frame_gap == 2


def test_error_bad_chunk_settings():
    with pytest.raises(PSGConfigError, match="n_action_steps"):
        make_config(chunk_size=4, n_action_steps=8)


# --- inputs beyond the CLS latent: patch readout, true state ---------------------------------------------------
def test_patch_readout_reads_where_things_are_and_keeps_the_latent():
    policy = PSGJEPAPolicy(make_config(readout=ReadoutSpec(type="patches", queries=3, value_dim=4)))
    assert policy.predict_action_chunk(frames(batch=3)).shape == (3, 8, A)
    # The readout's coordinates are a soft-argmax: a query that attends to one patch returns that patch's place.
    pool = policy.model.readout
    rows, cols = policy.model.encoder.patch_grid
    patches = torch.zeros(1, rows * cols, pool.norm.normalized_shape[0])
    with torch.no_grad():
        pool.key.weight.copy_(torch.eye(pool.key.in_features))
        pool.key.bias.zero_()
        pool.position.zero_()
        pool.position[rows * cols - 1] = 1e4 * pool.queries[0] / pool.queries[0].norm()  # bottom-right patch
    where = pool(patches).view(1, 3, -1)[0, 0, -2:]
    assert torch.allclose(where, torch.tensor([1.0, 1.0]), atol=1e-3)
    # The world model's latent is one part of the features, unchanged.
    images = [torch.rand(2, 2, 3, H, W)]
    tokens = policy.model.encode(images)
    assert torch.allclose(policy.model.encoder.latent(tokens)[:, 0], policy.model.encoder(images[0]), atol=1e-5)


def test_a_state_only_policy_has_no_encoder_and_needs_its_inputs():
    inputs, outputs = features()
    inputs["observation.environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(7,))
    cfg = PSGJEPAConfig(input_features=inputs, output_features=outputs, device="cpu", camera_keys=[],
                        env_state="input", head=HeadSpec(hidden_dim=32))
    policy = PSGJEPAPolicy(cfg)
    assert policy.model.encoder is None
    obs = {"observation.state": torch.randn(2, S), "observation.environment_state": torch.randn(2, 7)}
    assert policy.select_action(obs).shape == (2, A)
    with pytest.raises(ValueError, match="include_env_state"):
        policy.predict_action_chunk({"observation.state": torch.randn(2, S)})
    cfg = PSGJEPAConfig(input_features=inputs, output_features=outputs, device="cpu", camera_keys=[],
                        use_proprio=False)
    with pytest.raises(ValueError, match="no input"):
        PSGJEPAPolicy(cfg)
    inputs.pop("observation.environment_state")
    with pytest.raises(ValueError, match="env_state=none"):
        PSGJEPAPolicy(PSGJEPAConfig(input_features=inputs, output_features=outputs, device="cpu",
                                    env_state="input"))


def test_an_unknown_visual_readout_is_refused():
    with pytest.raises(PSGConfigError, match="patches"):
        make_config(readout=ReadoutSpec(type="spatial"))


def test_temporal_ensembling_averages_every_prediction_for_a_step():
    with pytest.raises(PSGConfigError, match="n_action_steps=1"):
        make_config(temporal_ensemble_coeff=0.01, chunk_size=4, n_action_steps=4)
    policy = PSGJEPAPolicy(make_config(temporal_ensemble_coeff=0.0, chunk_size=4, n_action_steps=1)).eval()
    obs = [frames(batch=1) for _ in range(3)]
    policy.reset()
    predicted = []
    original = policy.predict_action_chunk

    def spy(batch):
        out = original(batch)
        predicted.append(out.clone())
        return out

    policy.predict_action_chunk = spy
    acts = [policy.select_action(o) for o in obs]
    assert len(predicted) == 3  # one query per step
    # coeff 0: the action of step 2 is the plain mean of what the three queries predicted for step 2
    expected = torch.stack([predicted[0][:, 2], predicted[1][:, 1], predicted[2][:, 0]]).mean(0)
    assert torch.allclose(acts[2], expected, atol=1e-6)
    assert torch.allclose(acts[0], predicted[0][:, 0])


def test_building_a_policy_on_an_encoder_checkpoint_reads_it_once(encoder_ckpt):
    from lerobot_psg.pretrain.loading import _read_checkpoint_dir

    _read_checkpoint_dir.cache_clear()
    cfg = make_config(encoder_path=str(encoder_ckpt))  # frame_gap is read from the checkpoint here
    PSGJEPAPolicy(cfg)  # geometry checks and the encoder weights
    assert _read_checkpoint_dir.cache_info().misses == 1
    assert cfg.frame_gap == 3


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_a_non_finite_state_never_becomes_an_action(bad):
    policy = PSGJEPAPolicy(make_config())
    obs = frames(batch=2)
    obs["observation.state"][1, 0] = bad
    with pytest.raises(ValueError, match=r"observation.state holds NaN or inf \(batch rows \[1\]\)"):
        policy.select_action(obs)
    image = frames(batch=1)
    image[CAM][0, 0, 0, 0] = bad
    with pytest.raises(ValueError, match=f"{CAM} holds NaN"):
        policy.predict_action_chunk(image)


def test_lerobot_windows_only_cameras_and_action_for_the_policy(synthetic_dataset):
    """State is read at the current step: LeRobot does not query windows of it (lerobot_psg/dataset_windows.py)."""
    from lerobot.datasets import factory
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig

    meta = LeRobotDatasetMetadata("local/synthetic_arm", root=synthetic_dataset)
    cfg = PSGJEPAConfig(frame_gap=2, chunk_size=4, n_action_steps=4)
    windows = factory.resolve_delta_timestamps(cfg, meta)
    assert set(windows) == {"observation.images.top", "action"}
    assert len(windows["observation.images.top"]) == 2 and len(windows["action"]) == 4
    assert factory.resolve_delta_timestamps(PSGJEPAConfig(preload_encoded=True, freeze_encoder=True), meta) is None


def test_preloading_an_encoder_that_trains_is_refused():
    # The stored outputs are a frozen encoder's: a fine-tuned one would train on stale latents.
    with pytest.raises(PSGConfigError, match="preload_encoded=true trains on a frozen encoder's stored outputs"):
        PSGJEPAConfig(preload_encoded=True, freeze_encoder=False)
