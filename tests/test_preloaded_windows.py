"""psg_world_model's preload_state_actions (lerobot_psg/pretrain/preloaded_windows.py): the state and action windows
it builds from memory are LeRobot's own, tensor for tensor (padding at both ends of an episode included, a
1-element state feature included), and a lerobot-train run with it trains the same weights as one without it."""

import json
import subprocess

import numpy as np
import pytest
import torch
from conftest import cli
from safetensors.torch import load_file

from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy
from lerobot_psg.pretrain.processor_psg_world_model import make_psg_world_model_pre_post_processors

CAMERA = "observation.images.top"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """3 episodes of unequal length and a 1-element state feature (observation.gripper: LeRobot returns it without
    its feature axis)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("data") / "windows"
    features = {CAMERA: {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]},
                "observation.state": {"dtype": "float32", "shape": (3,), "names": ["q1", "q2", "q3"]},
                "observation.gripper": {"dtype": "float32", "shape": (1,), "names": ["g"]},
                "action": {"dtype": "float32", "shape": (2,), "names": ["a1", "a2"]}}
    ds = LeRobotDataset.create(repo_id="local/windows", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for length in (13, 9, 17):
        for _ in range(length):
            ds.add_frame({CAMERA: rng.integers(0, 255, (8, 8, 3), dtype=np.uint8),
                          "observation.state": rng.normal(size=3).astype(np.float32),
                          "observation.gripper": rng.normal(size=1).astype(np.float32),
                          "action": rng.normal(size=2).astype(np.float32), "task": "move"})
        ds.save_episode()
    ds.finalize()
    return root


def built(root, preload: bool = True) -> PSGWorldModelConfig:
    """The config lerobot-train would make for this dataset (its features), with or without the preload."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(LeRobotDatasetMetadata("local/windows", root=root).features)
    cfg = PSGWorldModelConfig(model_size="tiny", frameskip=2, num_frames=3, sigreg_num_proj=16, device="cpu",
                              state_keys=["observation.state", "observation.gripper"], preload_state_actions=preload)
    cfg.input_features = {k: f for k, f in features.items() if f.type is not FeatureType.ACTION}
    cfg.output_features = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    return cfg


def lerobot_batch(root, cfg: PSGWorldModelConfig, frames: list[int]):
    """What lerobot-train hands the policy for these frames: LeRobot's dataset with the config's delta timestamps
    for the keys it windows, collated and through the policy's preprocessor."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/windows", root=root)
    keys = cfg.windowed_keys(meta)
    delta = {k: [i / meta.fps for i in (cfg.action_delta_indices if k == "action" else cfg.observation_delta_indices)]
             for k in keys}
    ds = LeRobotDataset("local/windows", root=root, delta_timestamps=delta)
    batch = torch.utils.data.default_collate([ds[i] for i in frames])
    pre, _ = make_psg_world_model_pre_post_processors(cfg, meta.stats)
    return pre(batch), meta


def test_windows_from_memory_are_lerobots_windows(dataset):
    # Frames at each episode's start, middle and end (windows that LeRobot pads past the end), and across files.
    frames = [0, 5, 9, 12, 13, 17, 21, 22, 30, 38]
    tensors = {}
    for preload in (False, True):
        cfg = built(dataset, preload)
        batch, meta = lerobot_batch(dataset, cfg, frames)
        if preload:  # LeRobot windowed the camera alone: the state and action are single frames
            assert batch["observation.state"].ndim == 2 and batch["action"].ndim == 2
        else:
            assert batch["observation.state"].ndim == 3 and batch["action"].ndim == 3
        policy = PSGWorldModelPolicy(cfg, dataset_stats=meta.stats, dataset_meta=meta)
        tensors[preload] = policy._tensors(batch)
    lerobots, ours = tensors[False], tensors[True]
    assert set(lerobots) == set(ours)
    for name in lerobots:
        assert torch.equal(lerobots[name], ours[name]), name
    assert not ours["valid"].all() and ours["valid"][:, 0].all()  # padded frames were there, and matched
    assert ours["state"].shape == (len(frames), 3, 4)


def test_a_batch_of_frames_the_preloaded_dataset_does_not_hold_is_refused(dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/windows", root=dataset)
    cfg = built(dataset)
    policy = PSGWorldModelPolicy(cfg, dataset_stats=meta.stats, dataset_meta=meta)
    batch = {CAMERA: torch.zeros(2, 3, 3, 8, 8), "index": torch.tensor([3, 39])}  # 39 frames: 0..38
    with pytest.raises(ValueError, match="does not hold"):
        policy._tensors(batch)
    # No index, and LeRobot's single-frame action (the camera alone was windowed): what to do is named.
    with pytest.raises(ValueError, match=r"action windows of shape \(B, 4, A\), got \(2, 2\).*"
                                         r"preload_state_actions=false"):
        policy._tensors({CAMERA: torch.zeros(2, 3, 3, 8, 8), "action": torch.zeros(2, 2)})


def test_lerobot_train_with_and_without_it_trains_the_same_weights(dataset, tmp_path):
    common = ["--policy.type=psg_world_model", "--policy.model_size=tiny", "--policy.frameskip=2",
              "--policy.num_frames=3", "--policy.sigreg_num_proj=16",
              "--policy.state_keys=[observation.state,observation.gripper]", "--dataset.repo_id=local/windows",
              f"--dataset.root={dataset}", "--steps=6", "--save_freq=6", "--batch_size=4", "--num_workers=0",
              "--policy.device=cpu", "--wandb.enable=false", "--log_freq=1", "--seed=3"]
    weights = {}
    for preload in ("false", "true"):
        out = tmp_path / preload
        res = subprocess.run([cli("lerobot-train"), *common, f"--policy.preload_state_actions={preload}",
                              f"--output_dir={out}"], capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-3000:]
        model = out / "checkpoints" / "last" / "pretrained_model"
        assert json.loads((model / "config.json").read_text())["preload_state_actions"] is (preload == "true")
        weights[preload] = load_file(model / "model.safetensors")
    assert set(weights["false"]) == set(weights["true"])
    differ = [k for k in weights["false"] if not torch.equal(weights["false"][k], weights["true"][k])]
    assert not differ, differ[:5]
