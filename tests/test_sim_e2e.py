"""The real clients: stock ``lerobot-train --policy.type=act`` on a recorded dataset, then stock ``lerobot-eval
--env.type=aloha_fast`` on that checkpoint for one short episode (slow: ~1-2 min on 2 cores)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("gym_aloha")

BIN = Path(sys.executable).parent


def _run(args, timeout=900):
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "OMP_NUM_THREADS": "1",
           "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    res = subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=timeout, env=env)
    assert res.returncode == 0, (res.stdout[-3000:], res.stderr[-5000:])
    return res


def _train_tiny_act(root: Path, repo_id: str, out: Path) -> Path:
    """Stock lerobot-train --policy.type=act for 5 steps (a small model, no backbone download); returns the
    checkpoint's pretrained_model folder."""
    _run([BIN / "lerobot-train", "--policy.type=act", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
          "--policy.dim_model=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
          "--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.pretrained_backbone_weights=null",
          "--policy.push_to_hub=false", "--policy.device=cpu", "--num_workers=0", "--steps=5", "--batch_size=2",
          "--wandb.enable=false", f"--output_dir={out}"])
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.slow
def test_act_train_then_eval_on_aloha_fast(tmp_path):
    from lerobot_psg.sim.record import record_dataset

    root = record_dataset("aloha_transfer_cube", 2, tmp_path / "tc", image_size=64, episode_length=250,
                          progress=False)
    ckpt = _train_tiny_act(root, "local/aloha_transfer_cube", tmp_path / "act")
    assert (ckpt / "model.safetensors").is_file()
    eval_out = tmp_path / "eval"
    _run([BIN / "lerobot-eval", f"--policy.path={ckpt}", "--policy.device=cpu", "--env.type=aloha_fast",
          "--env.task=AlohaTransferCube-v0", "--env.image_size=64", "--env.episode_length=30",
          "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={eval_out}"])
    info = json.loads((eval_out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
    assert list((eval_out / "videos").rglob("*.mp4")), "lerobot-eval rendered no video through env.render()"


@pytest.mark.slow
def test_act_train_then_eval_on_ogbench_cube(tmp_path):
    pytest.importorskip("ogbench")
    from lerobot_psg.sim.record import record_dataset

    root = record_dataset("ogbench_cube_task", 2, tmp_path / "og", image_size=48, progress=False)
    ckpt = _train_tiny_act(root, "local/ogbench_cube_task", tmp_path / "act")
    eval_out = tmp_path / "eval"
    _run([BIN / "lerobot-eval", f"--policy.path={ckpt}",
          "--policy.device=cpu", "--env.type=ogbench_cube", "--env.task_ids=1,3", "--env.goal_image=false",
          "--env.image_size=48", "--env.episode_length=20", "--eval.n_episodes=1", "--eval.batch_size=1",
          f"--output_dir={eval_out}"])
    info = json.loads((eval_out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    assert sorted(t["task_id"] for t in info["per_task"]) == [0, 2]
