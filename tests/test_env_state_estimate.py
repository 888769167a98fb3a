"""psg_jepa's `env_state=estimate`: the object pose estimated from the cameras, trained on the recorded pose, read by
the head in its place. In training the head reads the recorded pose and only the estimator's own loss trains the
estimator; at eval the policy needs no env state and ignores one that is given. Through lerobot-train too."""

import json
import os
import subprocess

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_psg.errors import PSGConfigError
from lerobot_psg.policy.configuration_psg_jepa import HeadSpec, PSGJEPAConfig, ReadoutSpec
from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

CAM, ENV = "observation.images.top", "observation.environment_state"
H, W, S, E, A = 24, 32, 2, 7, 2


def make_config(recorded=True, **kwargs) -> PSGJEPAConfig:
    inputs = {CAM: PolicyFeature(type=FeatureType.VISUAL, shape=(3, H, W)),
              "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(S,))}
    if recorded:
        inputs[ENV] = PolicyFeature(type=FeatureType.ENV, shape=(E,))
    if not {"use_env_state", "estimate_env_state", "head_reads_visual"} & set(kwargs):
        kwargs.setdefault("env_state", "estimate+visual")
    return PSGJEPAConfig(input_features=inputs, output_features={"action": PolicyFeature(type=FeatureType.ACTION,
                         shape=(A,))}, device="cpu", model_size="tiny", head=HeadSpec(hidden_dim=32), chunk_size=4,
                         n_action_steps=4, **kwargs)


def training_batch(b=4):
    return {CAM: torch.rand(b, 2, 3, H, W), "observation.state": torch.randn(b, S), ENV: torch.randn(b, E),
            "action": torch.randn(b, 4, A), "action_is_pad": torch.zeros(b, 4, dtype=torch.bool)}


def test_bad_settings_are_refused_with_the_fix():
    with pytest.raises(PSGConfigError, match="drop --policy.use_env_state"):
        make_config(use_env_state=True, estimate_env_state=True)
    with pytest.raises(PSGConfigError, match="estimate_env_state=true"):
        make_config(estimate_env_state=False, head_reads_visual=False)
    with pytest.raises(PSGConfigError, match="choose one of none, input, estimate, estimate\\+visual"):
        make_config(env_state="estimated")
    with pytest.raises(PSGConfigError, match="env_state_loss_weight"):
        make_config(env_state_loss_weight=0.0)
    with pytest.raises(ValueError, match="--env_state"):
        PSGJEPAPolicy(make_config(recorded=False))
    with pytest.raises(ValueError, match="keep a camera"):
        PSGJEPAPolicy(make_config(camera_keys=[]))


@pytest.mark.parametrize("env_state", ["estimate+visual", "estimate"])
def test_training_loss_adds_the_estimate_and_the_head_reads_the_recorded_pose(env_state):
    torch.manual_seed(0)
    policy = PSGJEPAPolicy(make_config(env_state=env_state)).train()
    batch = training_batch()
    loss, info = policy.forward(batch)
    assert set(info) == {"l1_loss", "env_state_loss"}
    assert loss.item() == pytest.approx(info["l1_loss"] + info["env_state_loss"], rel=1e-5)
    # The estimator learns from its own loss only: the action loss does not reach it.
    policy.zero_grad()
    l1 = policy.training_loss(*policy._predict(batch, env_state_labels=batch[ENV])[:1], batch["action"],
                              batch["action_is_pad"])[0]
    l1.backward()
    assert all(p.grad is None or not p.grad.any() for p in policy.model.env_state_estimator.parameters())
    # In training the head reads the recorded pose: another pose changes the chunk, another image (bottleneck) not.
    with torch.no_grad():
        a = policy._predict(batch, env_state_labels=batch[ENV])[0]
        b = policy._predict(batch, env_state_labels=batch[ENV] + 1)[0]
        c = policy._predict({**batch, CAM: torch.rand_like(batch[CAM])}, env_state_labels=batch[ENV])[0]
    assert not torch.allclose(a, b)
    assert torch.allclose(a, c) != (env_state == "estimate+visual")


def test_at_eval_the_env_state_is_not_needed_and_a_given_one_is_ignored():
    torch.manual_seed(0)
    policy = PSGJEPAPolicy(make_config(env_state="estimate")).eval()
    obs = {CAM: torch.rand(2, 3, H, W), "observation.state": torch.randn(2, S)}
    chunk = policy.predict_action_chunk(obs)
    assert torch.equal(chunk, policy.predict_action_chunk({**obs, ENV: torch.randn(2, E)}))
    # The head reads the estimate, which follows the image.
    assert not torch.allclose(chunk, policy.predict_action_chunk({**obs, CAM: torch.rand(2, 3, H, W)}))
    assert policy.select_action(obs).shape == (2, A)


def test_the_estimator_learns_the_pose_from_the_image():
    """A pose that is a function of the image (its mean brightness) is learned to well below its spread."""
    torch.manual_seed(0)
    policy = PSGJEPAPolicy(make_config(env_state="estimate", optimizer_lr=3e-3))
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    def batch():
        b = training_batch(32)
        level = torch.rand(32)
        b[CAM] = level.view(32, 1, 1, 1, 1).expand(32, 2, 3, H, W).clone()
        b[ENV] = (level[:, None] - 0.5) * 3.4 * torch.ones(1, E)  # spread about 1, as normalized targets are
        return b
    policy.train()
    first = None
    for step in range(150):
        loss, info = policy.forward(batch())
        opt.zero_grad(); loss.backward(); opt.step()
        first = first if first is not None else info["env_state_loss"]
    assert info["env_state_loss"] < 0.1 * first


def test_lerobot_train_logs_the_estimate_loss_and_lerobot_eval_runs_without_env_state(tmp_path):
    from conftest import cli

    from lerobot_psg.sim.record import record_dataset

    root = tmp_path / "data"
    record_dataset("aloha_transfer_cube", num_episodes=1, root=root, image_size=(48, 64), cameras=("top",),
                   env_state=True, progress=False)
    common = ["--policy.device=cpu"]
    res = subprocess.run([cli("lerobot-train"), "--policy.type=psg_jepa", "--policy.model_size=tiny",
                          "--policy.env_state=estimate",
                          "--policy.head.hidden_dim=32", "--policy.chunk_size=4", "--policy.n_action_steps=4",
                          "--dataset.repo_id=local/aloha_transfer_cube", f"--dataset.root={root}", "--steps=3",
                          "--batch_size=4", "--num_workers=0", "--log_freq=1", f"--output_dir={tmp_path / 'p'}",
                          *common, "--wandb.enable=false"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "env_state_loss:" in res.stdout + res.stderr
    ckpt = tmp_path / "p" / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["env_state"] == "estimate"
    # aloha_fast without --env.include_env_state: the policy reads its estimate, not the env's cube pose.
    res = subprocess.run([cli("lerobot-eval"), f"--policy.path={ckpt}", "--env.type=aloha_fast",
                          "--env.task=AlohaTransferCube-v0", "--env.observation_height=48",
                          "--env.observation_width=64", "--env.episode_length=10", "--eval.n_episodes=1",
                          "--eval.batch_size=1", f"--output_dir={tmp_path / 'e'}", *common],
                         capture_output=True, text=True, timeout=600, env={**os.environ, "MUJOCO_GL": "egl"})
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads((tmp_path / "e" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


def test_the_pixels_readout_gives_the_estimator_a_normalized_thumbnail_of_each_frame():
    """readout.type=cls_pixels: per frame the latent, then the frame area-averaged to thumbnail_size^2 per channel
    and normalized like the encoder's input; the estimator reads both, the bottlenecked head neither."""
    policy = PSGJEPAPolicy(make_config(env_state="estimate", readout=ReadoutSpec(type="cls_pixels", thumbnail_size=2)))
    frames = torch.rand(3, 2, 3, H, W)
    visual = policy.model.encode([frames])  # (B, cameras, 2, latent + 3 * 2 * 2)
    enc = policy.model.encoder
    assert visual.shape == (3, 1, 2, enc.latent_dim + 12)
    thumb = visual[0, 0, 1, enc.latent_dim:].view(3, 2, 2)
    top_left = frames[0, 1, :, : H // 2, : W // 2].mean(dim=(-1, -2))
    expected = (top_left - enc.image_mean.view(3)) / enc.image_std.view(3)
    assert torch.allclose(thumb[:, 0, 0], expected, atol=1e-5)
    assert policy.model.env_state_estimator.net[1].in_features == 2 * (enc.latent_dim + 12)
    with pytest.raises(PSGConfigError, match="thumbnail_size"):
        make_config(readout=ReadoutSpec(type="cls_pixels", thumbnail_size=0))


@pytest.mark.parametrize("aliases, expected", [
    ({}, "none"), ({"use_env_state": True}, "input"), ({"estimate_env_state": True}, "estimate+visual"),
    ({"estimate_env_state": True, "head_reads_visual": False}, "estimate"),
    ({"use_env_state": False, "estimate_env_state": False, "head_reads_visual": True}, "none"),
    ({"env_state": "estimate", "head_reads_visual": False}, "estimate"),
    ({"env_state": "input", "use_env_state": True, "estimate_env_state": False}, "input")])
def test_the_deprecated_env_state_flags_mean_what_they_meant(aliases, expected):
    config = make_config(**aliases) if aliases else make_config(env_state="none")
    assert config.env_state == expected
    assert config.use_env_state is config.estimate_env_state is config.head_reads_visual is None  # not saved twice


def test_a_deprecated_env_state_flag_that_contradicts_env_state_is_refused():
    with pytest.raises(PSGConfigError, match="contradicts --policy.env_state=estimate: drop --policy.head_reads_vis"):
        make_config(env_state="estimate", head_reads_visual=True)
    with pytest.raises(PSGConfigError, match="contradicts --policy.env_state=input: drop --policy.estimate_env_st"):
        make_config(env_state="input", estimate_env_state=True)


def test_a_checkpoint_saved_with_the_deprecated_flags_loads(tmp_path):
    """config.json files written before env_state hold use_env_state, estimate_env_state and head_reads_visual."""
    policy = PSGJEPAPolicy(make_config(env_state="estimate"))
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    del saved["env_state"]
    saved.update(use_env_state=False, estimate_env_state=True, head_reads_visual=False)
    (tmp_path / "config.json").write_text(json.dumps(saved))
    loaded = PSGJEPAPolicy.from_pretrained(tmp_path)
    assert loaded.config.env_state == "estimate"
    torch.testing.assert_close(loaded.state_dict(), policy.state_dict(), rtol=0, atol=0)


def test_the_policy_returns_the_estimate_its_head_reads_from_the_cameras_alone():
    torch.manual_seed(0)
    policy = PSGJEPAPolicy(make_config(env_state="estimate")).eval()
    frames = torch.rand(3, 2, 3, H, W)
    read = []
    policy.model.env_state_estimator.register_forward_hook(lambda module, inputs, out: read.append(out))
    policy.predict_action_chunk({CAM: frames, "observation.state": torch.randn(3, S)})
    estimate = policy.estimate_env_state({CAM: frames})  # no robot state needed
    assert estimate.shape == (3, E)
    torch.testing.assert_close(estimate, read[0])
    # A frame of another size goes through the resize the policy gives its input frames.
    larger = torch.nn.functional.interpolate(frames.flatten(0, 1), scale_factor=2).view(3, 2, 3, 2 * H, 2 * W)
    torch.testing.assert_close(policy.estimate_env_state({CAM: larger}), estimate)
    with pytest.raises(ValueError, match="--policy.env_state=estimate"):
        PSGJEPAPolicy(make_config(env_state="input")).estimate_env_state({CAM: frames})
