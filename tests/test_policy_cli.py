"""psg_jepa through LeRobot's own CLIs on a tiny recorded ALOHA transfer-cube dataset: lerobot-train from a
pretrained encoder, --resume, lerobot-eval on the fast env, and (slow) lerobot-eval on the stock aloha env."""

import json
import shutil
import subprocess

import pytest
from conftest import cli
from safetensors.torch import load_file

COMMON = ["--batch_size=4", "--num_workers=0", "--policy.device=cpu", "--wandb.enable=false", "--log_freq=1"]
IMAGE_HW = (48, 64)  # not the encoder's 32 px: the policy must resize on its own, in training and at eval


def run(*args, timeout=600):
    res = subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-4000:])
    return res


@pytest.fixture(scope="module")
def aloha_dataset(tmp_path_factory):
    from lerobot_psg.sim.record import record_dataset

    root = tmp_path_factory.mktemp("data") / "aloha_transfer_cube"
    record_dataset("aloha_transfer_cube", num_episodes=2, root=root, image_size=IMAGE_HW, cameras=("top",),
                   progress=False)
    return root


@pytest.fixture(scope="module")
def trained(aloha_dataset, tmp_path_factory):
    """Pretrain a tiny grounded encoder, then train psg_jepa on it for 4 steps (checkpoints at 2 and 4)."""
    runs = tmp_path_factory.mktemp("runs")
    data = ["--dataset.repo_id=local/aloha_transfer_cube", f"--dataset.root={aloha_dataset}"]
    run(cli("lerobot-train"), "--policy.type=psg_world_model", "--policy.model_size=tiny", "--policy.frameskip=2",
        "--policy.sigreg_num_proj=32", *data, f"--output_dir={runs / 'wm'}", "--steps=2", *COMMON)
    res = run(cli("lerobot-train"), "--policy.type=psg_jepa", f"--policy.encoder_path={runs / 'wm'}",
              "--policy.head.hidden_dim=64", "--policy.chunk_size=4", "--policy.n_action_steps=4", *data,
              f"--output_dir={runs / 'policy'}", "--steps=4", "--save_freq=2", *COMMON)
    return runs, res


def test_train_from_pretrained_encoder(trained):
    runs, res = trained
    log = res.stdout + res.stderr
    assert "l1_loss:" in log and "Loaded the psg encoder" in log
    ckpt = runs / "policy" / "checkpoints" / "last" / "pretrained_model"
    assert sorted(p.name for p in (runs / "policy" / "checkpoints").iterdir()) == ["000002", "000004", "last"]
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["type"] == "psg_jepa" and cfg["push_to_hub"] is False
    assert cfg["frame_gap"] == 2 and cfg["encoder"]["embed_dim"] == 32
    assert cfg["encoder"]["camera"] == "observation.images.top"
    assert cfg["normalization_mapping"]["VISUAL"] == "IDENTITY"
    for name in ("policy_preprocessor.json", "policy_postprocessor.json", "train_config.json"):
        assert (ckpt / name).is_file(), name
    # Joint fine-tuning: the encoder moved away from the pretrained weights, in its own optimizer group.
    pretrained = load_file(runs / "wm" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors")
    trained_weights = load_file(ckpt / "model.safetensors")
    key = "model.encoder.projector.net.0.weight"
    assert not (trained_weights[key] == pretrained[key]).all()
    groups = json.loads((runs / "policy/checkpoints/last/training_state/optimizer_param_groups.json").read_text())
    assert len(groups) == 2


def test_resume_then_eval_on_aloha_fast_without_the_encoder_checkpoint(trained, tmp_path):
    runs, _ = trained
    # Neither resuming nor evaluating may reopen encoder_path: the policy checkpoint holds the encoder.
    shutil.move(runs / "wm", tmp_path / "wm_moved")
    res = run(cli("lerobot-train"), "--resume=true",
              f"--config_path={runs / 'policy/checkpoints/last/pretrained_model/train_config.json'}", "--steps=6")
    assert "Resuming" in res.stdout + res.stderr
    assert (runs / "policy/checkpoints/000006/pretrained_model/model.safetensors").is_file()

    out = tmp_path / "eval"
    run(cli("lerobot-eval"), f"--policy.path={runs / 'policy/checkpoints/last/pretrained_model'}",
        "--env.type=aloha_fast", "--env.task=AlohaTransferCube-v0", "--env.image_size=48",
        "--env.episode_length=25", "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
        f"--output_dir={out}")
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1 and 0.0 <= info["overall"]["pc_success"] <= 100.0


def test_eval_names_the_missing_camera(trained, tmp_path):
    """An env without the policy's camera fails before the rollout, naming the camera and --rename_map. (With a
    disjoint camera set LeRobot's own feature check fires first; a camera subset reaches the policy's check,
    covered in test_policy_unit.test_error_missing_camera_at_eval.)"""
    runs, _ = trained
    res = subprocess.run(
        [cli("lerobot-eval"), f"--policy.path={runs / 'policy/checkpoints/000004/pretrained_model'}",
         "--env.type=aloha_fast", "--env.cameras=angle", "--env.image_size=48", "--env.episode_length=5",
         "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu", f"--output_dir={tmp_path / 'e'}"],
        capture_output=True, text=True, timeout=600)
    assert res.returncode != 0
    assert "observation.images.top" in res.stderr and "--rename_map" in res.stderr


def test_a_new_encoder_path_on_a_policy_checkpoint_stops_lerobot_train(trained, aloha_dataset, tmp_path):
    runs, _ = trained
    res = subprocess.run(
        [cli("lerobot-train"), f"--policy.path={runs / 'policy/checkpoints/000004/pretrained_model'}",
         f"--policy.encoder_path={tmp_path / 'another_encoder'}", "--dataset.repo_id=local/aloha_transfer_cube",
         f"--dataset.root={aloha_dataset}", f"--output_dir={tmp_path / 'out'}", "--steps=1", *COMMON],
        capture_output=True, text=True, timeout=600)
    assert res.returncode != 0
    assert "cannot replace the encoder" in res.stdout + res.stderr


def test_task_conditioning_through_lerobot_train(tmp_path):
    """task.condition via the CLI: lerobot-train reads the task list of a two-task dataset; the reloaded policy
    acts differently per task string and rejects a task it was not trained on."""
    import torch
    from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset

    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    tasks = ["reach to the left", "reach to the right"]
    root = tmp_path / "two_tasks"
    make_synthetic_dataset(root, num_episodes=4, length=20, tasks=tuple(tasks))
    run(cli("lerobot-train"), "--policy.type=psg_jepa", "--policy.model_size=tiny", "--policy.task.condition=true",
        "--policy.head.hidden_dim=32", "--policy.chunk_size=2", "--policy.n_action_steps=2",
        "--dataset.repo_id=local/synthetic_arm", f"--dataset.root={root}", f"--output_dir={tmp_path / 'policy'}",
        "--steps=2", *COMMON)
    ckpt = tmp_path / "policy/checkpoints/last/pretrained_model"
    assert sorted(json.loads((ckpt / "config.json").read_text())["task"]["names"]) == tasks

    policy = PSGJEPAPolicy.from_pretrained(ckpt)
    obs = {"observation.images.top": torch.rand(1, 3, 24, 32), "observation.state": torch.zeros(1, 2)}
    left, right = (policy.predict_action_chunk({**obs, "task": [t]}) for t in tasks)
    assert not torch.equal(left, right)
    with pytest.raises(ValueError, match="not in the training data"):
        policy.predict_action_chunk({**obs, "task": ["stack the cubes"]})


def test_task_conditioned_policy_gets_the_env_task_in_lerobot_eval(aloha_dataset, tmp_path):
    """lerobot-eval passes the env's task_description as the batch's task; it is the string the recorder wrote."""
    data = ["--dataset.repo_id=local/aloha_transfer_cube", f"--dataset.root={aloha_dataset}"]
    run(cli("lerobot-train"), "--policy.type=psg_jepa", "--policy.model_size=tiny", "--policy.task.condition=true",
        "--policy.head.hidden_dim=32", "--policy.chunk_size=2", "--policy.n_action_steps=2", *data,
        f"--output_dir={tmp_path / 'policy'}", "--steps=1", *COMMON)
    out = tmp_path / "eval"
    run(cli("lerobot-eval"), f"--policy.path={tmp_path / 'policy/checkpoints/last/pretrained_model'}",
        "--env.type=aloha_fast", "--env.image_size=48", "--env.episode_length=4", "--eval.n_episodes=1",
        "--eval.batch_size=1", "--policy.device=cpu", f"--output_dir={out}")
    assert json.loads((out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


@pytest.mark.slow
def test_same_checkpoint_evaluates_on_the_stock_aloha_env(trained, tmp_path):
    """gym-aloha renders 480x640 whatever the training size; the encoder resizes the frames itself."""
    runs, _ = trained
    out = tmp_path / "eval_stock"
    run(cli("lerobot-eval"), f"--policy.path={runs / 'policy/checkpoints/000004/pretrained_model'}",
        "--env.type=aloha", "--env.task=AlohaTransferCube-v0", "--env.episode_length=20", "--eval.n_episodes=1",
        "--eval.batch_size=1", "--policy.device=cpu", f"--output_dir={out}")
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
