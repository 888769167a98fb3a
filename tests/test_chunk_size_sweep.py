"""benchmarks/chunk_size_sweep.py trains psg_jepa's head on cached frozen-encoder latents instead of running
lerobot-train: its batches must be exactly what lerobot-train would feed the head (same frames, padding, targets)."""

import importlib.util
from pathlib import Path

import pytest
import torch
from torch.utils.data import default_collate

REPO_ID = "local/synthetic_arm"


@pytest.fixture(scope="module")
def sweep():
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "chunk_size_sweep.py"
    spec = importlib.util.spec_from_file_location("chunk_size_sweep", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cached_head_batch_equals_the_lerobot_train_window(sweep, synthetic_dataset):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table
    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig

    meta = LeRobotDatasetMetadata(REPO_ID, root=synthetic_dataset)
    cfg = PSGJEPAConfig(model_size="tiny", freeze_encoder=True, frame_gap=3, chunk_size=6, n_action_steps=6,
                        head_hidden_dim=32, device="cpu")
    policy = make_policy(cfg, ds_meta=meta).eval()
    preprocessor, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    table = load_frame_table(DatasetArgs(repo_id=REPO_ID, root=str(synthetic_dataset)))
    cache = sweep.cache_inputs(policy, preprocessor, table, REPO_ID, batch_size=32)

    # 4 episodes of 40 frames: episode starts (earlier frame clamped), mid-episode, and ends (padded chunks).
    t = torch.tensor([0, 1, 2, 3, 20, 36, 39, 40, 41, 79, 120, 159])
    features, state, actions, is_pad = sweep.head_batch(cache, sweep.episode_bounds(table.episode), t,
                                                        cfg.frame_gap, cfg.chunk_size)

    dataset = LeRobotDataset(REPO_ID, root=synthetic_dataset,
                             delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    batch = preprocessor(default_collate([dataset[int(i)] for i in t]))
    images, expected_state, _ = policy._model_inputs(batch)
    with torch.no_grad():
        expected = policy.model.encode(images)
    assert torch.allclose(features, expected, atol=1e-5)
    assert torch.allclose(state, expected_state, atol=1e-5)
    assert torch.equal(is_pad, batch["action_is_pad"]) and is_pad.any() and not is_pad.all()
    assert torch.allclose(actions, batch["action"], atol=1e-5)
