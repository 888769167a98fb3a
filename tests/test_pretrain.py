"""The pretraining stage through LeRobot: real lerobot-train runs, resume, the checkpoint loader, bad input."""

import json
import shutil
import subprocess

import pytest
import torch
from conftest import cli
from safetensors.torch import load_file

from lerobot_psg.pretrain.loading import load_encoder, load_world_model, resolve_checkpoint_dir

TRAIN_ARGS = ["--policy.model_size=tiny", "--policy.frameskip=2", "--policy.sigreg_num_proj=64",
              "--batch_size=4", "--num_workers=0", "--policy.device=cpu", "--wandb.enable=false", "--log_freq=1"]


def train(dataset, out, *extra, steps=4, command="lerobot-train"):
    policy_type = ["--policy.type=psg_world_model"] if command == "lerobot-train" else []
    cmd = [cli(command), *policy_type, "--dataset.repo_id=local/synthetic_arm",
           f"--dataset.root={dataset}", f"--output_dir={out}", f"--steps={steps}", "--save_freq=2", *TRAIN_ARGS,
           *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def psg_run(synthetic_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "psg"
    res = train(synthetic_dataset, out, "--policy.variant=psg")
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res


def test_train_logs_every_term_and_writes_checkpoints(psg_run):
    out, res = psg_run
    log = res.stdout + res.stderr
    for term in ("fwd:", "sigreg:", "static:", "dynamic:", "static_weighted:", "dynamic_weighted:"):
        assert term in log, term
    assert "Delta q spread per horizon" in log
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["000002", "000004", "last"]
    cfg = json.loads((out / "checkpoints/last/pretrained_model/config.json").read_text())
    assert cfg["type"] == "psg_world_model" and cfg["variant"] == "psg" and cfg["image_size"] == 32
    assert cfg["push_to_hub"] is False


def test_loader_reads_the_checkpoint_bit_exact(psg_run):
    out, _ = psg_run
    model = load_world_model(out)
    saved = load_file(out / "checkpoints/last/pretrained_model/model.safetensors")
    state = model.state_dict()
    assert {f"model.{k}" for k in state} == set(saved)
    for k, v in state.items():
        assert torch.equal(v, saved[f"model.{k}"]), k
    # Delta q statistics come from the dataset (not the identity defaults) and travel with the checkpoint.
    assert not torch.equal(model.dq_scale, torch.ones_like(model.dq_scale))
    assert (model.dq_scale[2] > model.dq_scale[0]).all()  # longer horizons move the joints further
    assert not model.training
    enc = load_encoder(out / "checkpoints/000002/pretrained_model")
    assert enc(torch.rand(2, 3, 96, 128)).shape == (2, enc.latent_dim)


def test_resume_continues_at_the_saved_step(psg_run):
    out, _ = psg_run
    cmd = [cli("lerobot-train"), "--resume=true",
           f"--config_path={out}/checkpoints/last/pretrained_model/train_config.json", "--steps=6"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    log = res.stdout + res.stderr
    assert "step:5" in log and "step:1 " not in log
    assert (out / "checkpoints/000006/pretrained_model/model.safetensors").is_file()
    step = json.loads((out / "checkpoints/last/training_state/training_step.json").read_text())
    assert step["step"] == 6


def test_psg_and_lewm_checkpoints_give_latents_of_the_same_shape(psg_run, synthetic_dataset, tmp_path):
    # The lewm baseline goes through the console alias, which only fills in defaults for lerobot-train.
    res = train(synthetic_dataset, tmp_path / "lewm", "--policy.variant=lewm", steps=2, command="lerobot-psg-pretrain")
    assert res.returncode == 0, res.stderr[-3000:]
    log = res.stdout + res.stderr
    assert "sigreg:" in log and "static:" not in log and "dynamic:" not in log
    psg, lewm = load_world_model(psg_run[0]), load_world_model(tmp_path / "lewm")
    images = torch.rand(3, 4, 3, 24, 32)
    assert psg.encode(images).shape == lewm.encode(images).shape == (3, 4, psg.cfg.embed_dim)
    n = [sum(p.numel() for p in m.encoder.parameters()) for m in (psg, lewm)]
    assert n[0] == n[1]
    assert psg.state_head is not None and lewm.state_head is None


def test_hub_repo_id_resolves_offline_from_the_cache_layout(psg_run, tmp_path, monkeypatch):
    out, _ = psg_run
    cache = tmp_path / "hub"
    commit = "0123456789abcdef0123456789abcdef01234567"
    repo = cache / "models--psg--world-model-tiny"
    snap = repo / "snapshots" / commit
    snap.mkdir(parents=True)
    for name in ("config.json", "model.safetensors"):
        shutil.copy(out / "checkpoints/last/pretrained_model" / name, snap / name)
    (repo / "refs").mkdir()
    (repo / "refs/main").write_text(commit)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    import huggingface_hub.constants as hc

    monkeypatch.setattr(hc, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(hc, "HF_HUB_OFFLINE", True)
    assert resolve_checkpoint_dir("psg/world-model-tiny") == snap
    a, b = load_world_model("psg/world-model-tiny"), load_world_model(out)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k])
    from lerobot_psg.errors import CheckpointNotFoundError

    with pytest.raises(CheckpointNotFoundError, match="not in the local HF cache.*hf download psg/not-in-cache"):
        load_world_model("psg/not-in-cache")


def test_loader_refuses_other_checkpoint_types(tmp_path, psg_run):
    out, _ = psg_run
    other = tmp_path / "act"
    shutil.copytree(out / "checkpoints/last/pretrained_model", other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["type"] = "act"
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="'act' checkpoint, not a psg_world_model"):
        load_world_model(other)
    with pytest.raises(FileNotFoundError, match="holds no config.json"):
        load_world_model(tmp_path)
    # Weights of another size than the config says: refused, not silently half-loaded.
    bigger = tmp_path / "bigger"
    shutil.copytree(out / "checkpoints/last/pretrained_model", bigger)
    cfg = json.loads((bigger / "config.json").read_text())
    cfg["embed_dim"] = 48
    (bigger / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="tensor.* of another shape.*keep config.json and model.safetensors"):
        load_world_model(bigger)


# --- bad input, through LeRobot's own factory (what lerobot-train calls) ----------------------------------------
def make(root, repo_id="local/synthetic_arm", **overrides):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    kwargs = dict(model_size="tiny", frameskip=2, sigreg_num_proj=16, device="cpu") | overrides
    cfg = PSGWorldModelConfig(**kwargs)
    return make_policy(cfg, ds_meta=LeRobotDatasetMetadata(repo_id, root=root))


def test_missing_state_names_available_keys(synthetic_dataset_no_state):
    with pytest.raises(ValueError, match=r"state key\(s\) \['observation.state'\] are not in the dataset"):
        make(synthetic_dataset_no_state, repo_id="local/no_state")


def test_unknown_camera_lists_the_cameras(synthetic_dataset):
    with pytest.raises(ValueError, match=r"Available cameras: \['observation.images.top'\]"):
        make(synthetic_dataset, camera_key="observation.images.wrist")


def test_joint_indices_out_of_range(synthetic_dataset):
    with pytest.raises(ValueError, match=r"joint_indices \[0, 5\] out of range .* size 2"):
        make(synthetic_dataset, joint_indices=[0, 5])


def test_episodes_shorter_than_a_window(synthetic_dataset):
    with pytest.raises(ValueError, match="every episode of the dataset is shorter than one training window"):
        make(synthetic_dataset, frameskip=20)


def test_unknown_variant_and_size():
    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    from lerobot_psg.errors import PSGConfigError

    with pytest.raises(PSGConfigError, match="Unknown variant 'psj'. Choose one of: action_idm, adjacent"):
        PSGWorldModelConfig(variant="psj", device="cpu")
    with pytest.raises(PSGConfigError, match="Unknown model_size"):
        PSGWorldModelConfig(model_size="huge", device="cpu")
    with pytest.raises(PSGConfigError, match="num_frames must be >= 2"):
        PSGWorldModelConfig(num_frames=1, device="cpu")


def test_config_errors_reach_the_cli_user(synthetic_dataset, tmp_path):
    # draccus hides ValueErrors raised while a config is built; ours must still be readable on the command line.
    res = train(synthetic_dataset, tmp_path / "bad", "--policy.variant=psj", steps=1)
    assert res.returncode != 0
    assert "Unknown variant 'psj'. Choose one of" in res.stdout + res.stderr


def test_non_finite_loss_stops_and_names_the_term(synthetic_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    policy = make(synthetic_dataset, preload_state_actions=False)  # the NaN is put in the batch's own windows
    meta_cfg = policy.config
    ds = LeRobotDataset("local/synthetic_arm", root=synthetic_dataset,
                        delta_timestamps={k: [i / 10 for i in meta_cfg.observation_delta_indices]
                                          for k in ("observation.images.top", "observation.state")}
                        | {"action": [i / 10 for i in meta_cfg.action_delta_indices]})
    item = ds[0]
    batch = {k: v.unsqueeze(0).repeat(2, *([1] * v.ndim)) for k, v in item.items() if torch.is_tensor(v)}
    loss, logs = policy.forward(batch)
    assert set(logs) >= {"fwd", "sigreg", "static", "dynamic"} and torch.isfinite(loss)
    batch["observation.state"][0, 1, 0] = float("nan")
    with pytest.raises(FloatingPointError, match=r"non-finite loss term\(s\) \['static', 'dynamic'\]"):
        policy.forward(batch)


def test_world_model_does_not_act():
    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
    from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy

    assert PSGWorldModelConfig.__name__.endswith("Config")
    from lerobot_psg.errors import NotAPolicyError

    with pytest.raises(NotAPolicyError, match="--policy.type=psg_jepa --policy.encoder_path"):
        PSGWorldModelPolicy.select_action(None, {})


def test_pretrain_alias_only_adds_missing_defaults():
    from lerobot_psg.pretrain.cli import default_args

    args = default_args(["--policy.push_to_hub=true", "--dataset.repo_id=x"])
    assert "--policy.type=psg_world_model" in args and not any(a.startswith("--policy.push_to_hub") for a in args)
    assert default_args(["--resume=true", "--config_path=a.json"]) == []


def test_extra_state_keys_and_joint_subset(synthetic_dataset):
    policy = make(synthetic_dataset, state_keys=["observation.state", "observation.ee_pos"], joint_indices=[1])
    cfg = policy.model.cfg
    assert (cfg.state_dim, cfg.joint_dim) == (4, 1)
    assert policy.model.dq_scale.shape == (3, 1) and policy.model.state_head.net[-1].out_features == 4


def test_a_dataset_without_recording_facts_warns_which_flag_is_missing(synthetic_dataset, caplog):
    with caplog.at_level("WARNING"):
        policy = make(synthetic_dataset)
    assert policy.config.joint_indices is None
    assert "--policy.joint_indices" in caplog.text


def test_lerobot_windows_only_the_keys_the_world_model_reads(synthetic_dataset, tmp_path):
    """Each windowed key is one HF-dataset query per sample (lerobot_psg/dataset_windows.py): probe targets and
    cameras the world model does not train on come back as single frames."""
    from lerobot.datasets import factory
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    def resolve_delta_timestamps(cfg, meta):  # looked up at call time, as make_dataset does
        return factory.resolve_delta_timestamps(cfg, meta)

    meta = LeRobotDatasetMetadata("local/synthetic_arm", root=synthetic_dataset)
    assert "observation.ee_pos" in meta.features
    # By default the policy builds the state and action windows itself (preload_state_actions): the camera alone.
    assert set(resolve_delta_timestamps(PSGWorldModelConfig(frameskip=2), meta)) == {"observation.images.top"}
    windows = resolve_delta_timestamps(PSGWorldModelConfig(frameskip=2, preload_state_actions=False), meta)
    assert set(windows) == {"observation.images.top", "observation.state", "action"}
    assert len(windows["observation.images.top"]) == 4 and len(windows["action"]) == 6
    grounded_on_ee = PSGWorldModelConfig(frameskip=2, state_keys=["observation.state", "observation.ee_pos"],
                                         preload_state_actions=False)
    assert "observation.ee_pos" in resolve_delta_timestamps(grounded_on_ee, meta)

    two_cameras = make_synthetic_dataset(tmp_path / "two", num_episodes=1, length=12, extra_cameras=("side",))
    meta2 = two_cameras.meta
    assert set(resolve_delta_timestamps(PSGWorldModelConfig(frameskip=2), meta2)) >= {"observation.images.top"}
    assert "observation.images.side" not in resolve_delta_timestamps(PSGWorldModelConfig(frameskip=2), meta2)
    assert "observation.images.top" not in resolve_delta_timestamps(
        PSGWorldModelConfig(frameskip=2, camera_key="observation.images.side"), meta2)
