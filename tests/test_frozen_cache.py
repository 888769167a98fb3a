"""lerobot_psg.policy.frozen_cache trains psg_jepa's head on cached frozen-encoder inputs instead of running
lerobot-train: its batches must be exactly what lerobot-train would feed the policy (same frames, padding, targets),
and a step on them must equal a step of the policy's own forward."""

import pytest
import torch
from torch.utils.data import default_collate

REPO_ID = "local/synthetic_arm"


@pytest.mark.parametrize("readout", ["cls", "patches"])
def test_cached_head_batch_equals_the_lerobot_train_window(synthetic_dataset, readout):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table
    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig
    from lerobot_psg.policy.frozen_cache import cache_inputs, episode_bounds, head_batch
    from lerobot_psg.policy.modeling_psg_jepa import chunk_l1_loss

    meta = LeRobotDatasetMetadata(REPO_ID, root=synthetic_dataset)
    cfg = PSGJEPAConfig(model_size="tiny", freeze_encoder=True, frame_gap=3, chunk_size=6, n_action_steps=6,
                        head_hidden_dim=32, visual_readout=readout, readout_queries=2, readout_value_dim=8,
                        device="cpu")
    policy = make_policy(cfg, ds_meta=meta).eval()
    preprocessor, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    table = load_frame_table(DatasetArgs(repo_id=REPO_ID, root=str(synthetic_dataset)))
    cache = cache_inputs(policy, preprocessor, table, REPO_ID, batch_size=32, progress=False)

    # 4 episodes of 40 frames: episode starts (earlier frame clamped), mid-episode, and ends (padded chunks).
    t = torch.tensor([0, 1, 2, 3, 20, 36, 39, 40, 41, 79, 120, 159])
    visual, state, env_state, actions, is_pad = head_batch(cache, episode_bounds(cache.episode), t, cfg.frame_gap,
                                                           cfg.chunk_size)

    dataset = LeRobotDataset(REPO_ID, root=synthetic_dataset,
                             delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    batch = preprocessor(default_collate([dataset[int(i)] for i in t]))
    images, expected_state, expected_env_state, _ = policy._model_inputs(batch)
    with torch.no_grad():
        expected = policy.model.encode(images)
    assert visual.shape == expected.shape
    assert torch.allclose(visual, expected, atol=1e-5)
    assert torch.allclose(state, expected_state, atol=1e-5)
    assert env_state is None and expected_env_state is None
    assert torch.equal(is_pad, batch["action_is_pad"]) and is_pad.any() and not is_pad.all()
    assert torch.allclose(actions, batch["action"], atol=1e-5)
    # The loss on cached inputs is the policy's own training loss on that batch.
    policy.train()
    with torch.no_grad():
        cached_loss = chunk_l1_loss(policy.model.decode(visual, state, env_state), actions, is_pad)
        loss, _ = policy.forward(batch)
    assert torch.allclose(cached_loss, loss, atol=1e-5)


def test_the_cache_refuses_an_encoder_that_trains(synthetic_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table
    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig
    from lerobot_psg.policy.frozen_cache import cache_inputs

    meta = LeRobotDatasetMetadata(REPO_ID, root=synthetic_dataset)
    policy = make_policy(PSGJEPAConfig(model_size="tiny", head_hidden_dim=32, device="cpu"), ds_meta=meta)
    preprocessor, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    table = load_frame_table(DatasetArgs(repo_id=REPO_ID, root=str(synthetic_dataset)))
    with pytest.raises(ValueError, match="freeze_encoder=true"):
        cache_inputs(policy, preprocessor, table, REPO_ID)
