"""Pretraining on LeRobot's streaming dataset (--dataset.streaming=true) and the bounded-memory dataset statistics."""

import subprocess

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import cli
from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset

from lerobot_psg.pretrain.statistics import delta_q_statistics, episode_lengths, iter_episodes, read_columns


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("stream") / "arm"
    make_synthetic_dataset(root, num_episodes=2, length=16)
    return root


def test_streaming_pretraining_runs_through_lerobot_train(tiny_dataset, tmp_path):
    # One worker: LeRobot 0.6.1 gives a streaming dataset num_workers shards, so 0 workers would read nothing.
    cmd = [cli("lerobot-train"), "--policy.type=psg_world_model", "--dataset.repo_id=local/synthetic_arm",
           f"--dataset.root={tiny_dataset}", "--dataset.streaming=true", f"--output_dir={tmp_path / 'run'}",
           "--steps=2", "--batch_size=4", "--num_workers=1", "--save_checkpoint=false", "--policy.model_size=tiny",
           "--policy.frameskip=2", "--policy.sigreg_num_proj=16", "--policy.device=cpu", "--wandb.enable=false",
           "--log_freq=1", "--dataloader_multiprocessing_context=fork"]  # fork: the worker skips re-importing torch
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    log = res.stdout + res.stderr
    assert res.returncode == 0, log[-3000:]
    assert "Delta q spread per horizon" in log and "End of training" in log
    step2 = next(line for line in log.splitlines() if "step:2 " in line)
    loss = float(step2.split("loss:")[1].split()[0])
    assert np.isfinite(loss) and "sigreg:" in step2 and "dynamic:" in step2


def test_pretrain_alias_streams_with_one_worker_and_refuses_none():
    from lerobot_psg.pretrain.cli import check_args, default_args

    assert "--num_workers=1" in default_args(["--dataset.streaming=true", "--dataset.repo_id=x"])
    assert not any(a.startswith("--num_workers=1") for a in default_args(["--dataset.repo_id=x"]))
    assert "--num_workers=2" not in default_args(["--dataset.streaming=true", "--num_workers=2"])
    assert "needs --num_workers=1 or more" in check_args(["--dataset.streaming=true", "--num_workers=0"])
    assert check_args(["--dataset.streaming=true", "--num_workers=1"]) is None
    assert check_args(["--num_workers=0"]) is None


def _reference_delta_q(root, key, frameskip, num_frames):
    """The whole-column computation the per-episode one replaces."""
    cols = read_columns(root, [key, "episode_index"])
    q, ep = cols[key].astype(np.float64), cols["episode_index"]
    means, stds = [], []
    for k in range(1, num_frames):
        gap = k * frameskip
        d = np.concatenate([q[ep == e][gap:] - q[ep == e][:-gap] for e in np.unique(ep) if (ep == e).sum() > gap])
        means.append(d.mean(0))
        stds.append(d.std(0))
    return np.stack(means), np.stack(stds)


def test_delta_q_statistics_per_episode_equal_the_whole_column_ones(tiny_dataset):
    for frameskip, num_frames in [(1, 4), (2, 4), (5, 3)]:
        mean, std = delta_q_statistics(tiny_dataset, "observation.state", None, frameskip, num_frames)
        ref_mean, ref_std = _reference_delta_q(tiny_dataset, "observation.state", frameskip, num_frames)
        np.testing.assert_allclose(mean, ref_mean, atol=1e-12)
        np.testing.assert_allclose(std, ref_std, rtol=1e-10)
    assert episode_lengths(tiny_dataset).tolist() == [16, 16]


def test_an_episode_split_across_files_is_joined(tmp_path):
    """Episode 1 continues from file-000 into file-001; frames are shuffled inside each file."""
    rng = np.random.default_rng(0)
    (tmp_path / "data/chunk-000").mkdir(parents=True)
    q = rng.normal(size=(30, 2)).cumsum(0)
    ep = np.array([0] * 10 + [1] * 12 + [2] * 8)
    for name, sl in [("file-000", slice(0, 15)), ("file-001", slice(15, 30))]:
        idx = np.arange(30)[sl]
        perm = rng.permutation(len(idx))
        table = pa.table({"observation.state": pa.array(q[sl][perm].tolist(), pa.list_(pa.float32())),
                          "episode_index": ep[sl][perm], "index": idx[perm]})
        pq.write_table(table, tmp_path / f"data/chunk-000/{name}.parquet")
    got = {e: c["index"].tolist() for e, c in iter_episodes(tmp_path, ["observation.state"])}
    assert got == {0: list(range(10)), 1: list(range(10, 22)), 2: list(range(22, 30))}
    assert episode_lengths(tmp_path).tolist() == [10, 12, 8]
    mean, std = delta_q_statistics(tmp_path, "observation.state", [1], 2, 3)
    ref_mean, ref_std = _reference_delta_q(tmp_path, "observation.state", 2, 3)
    np.testing.assert_allclose(mean, ref_mean[:, [1]], atol=1e-6)
    np.testing.assert_allclose(std, ref_std[:, [1]], rtol=1e-6)
