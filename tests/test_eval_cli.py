"""Every evaluation command runs end to end on tiny data, through the real console scripts."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset  # noqa: E402

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "WANDB_MODE": "disabled"}
REPO = "local/synthetic_arm"


def _without_decoder_noise(text: str) -> str:
    # lerobot prints a long torchcodec/FFmpeg loading traceback on machines without FFmpeg; keep the real error.
    cut = text.rfind("Falling back to 'pyav'")
    return text[cut:] if cut >= 0 else text


def run(script, *args, check=True):
    proc = subprocess.run([str(BIN / script), *args], env=ENV, capture_output=True, text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n"
                             f"{_without_decoder_noise(proc.stderr)[-4000:]}")
    return proc


def pretrain(tmp, dataset, out, *extra, variant="psg"):
    run("lerobot-train", "--policy.type=psg_world_model", f"--policy.variant={variant}",
        "--policy.model_size=tiny", "--policy.frameskip=2", "--policy.sigreg_num_proj=64",
        f"--dataset.repo_id={REPO}", f"--dataset.root={tmp / dataset}", "--steps=2", "--batch_size=4",
        "--num_workers=0", "--policy.device=cpu", f"--output_dir={tmp / out}", "--save_freq=2",
        "--wandb.enable=false", *extra)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A tiny dataset and one psg and one lewm checkpoint of the real pretraining stage, both pretrained with the
    last 2 of the 6 episodes held out (LeRobot's --dataset.eval_split), so the evaluations may test on those."""
    tmp = tmp_path_factory.mktemp("eval_cli")
    make_synthetic_dataset(tmp / "ds", num_episodes=6, length=40)
    for variant in ("psg", "lewm"):
        pretrain(tmp, "ds", variant, "--dataset.eval_split=0.3", variant=variant)
    return tmp


def dataset_args(tmp):
    return [f"--dataset.repo_id={REPO}", f"--dataset.root={tmp / 'ds'}"]


def test_probe_cli_compares_checkpoints_and_baselines(workdir):
    import timm
    from safetensors.torch import save_file

    weights = workdir / "vit_tiny.safetensors"  # a 'local weights file' for the timm baseline
    save_file(timm.create_model("vit_tiny_patch16_224", pretrained=False, num_classes=0).state_dict(), weights)
    out = workdir / "probe"
    proc = run("lerobot-psg-probe",
               f"--encoders=psg={workdir / 'psg'},lewm={workdir / 'lewm'},random:tiny,pixels:8,"
               f"vit=timm:vit_tiny_patch16_224@{weights}", "--timm_image_size=32", "--mlp_steps=50",
               *dataset_args(workdir), f"--output_dir={out}")
    payload = json.loads((out / "probes.json").read_text())
    assert set(payload["encoders"]) == {"psg", "lewm", "random:tiny", "pixels:8", "vit"}
    assert set(payload["results"]["single"]) == {"state", "ee_pos"}
    assert set(payload["results"]["pair"]) == {"Action", "StateChange"}
    assert not set(payload["split"]["train_episodes"]) & set(payload["split"]["test_episodes"])
    assert payload["split"]["test_episodes"] == [4, 5]  # exactly the episodes eval_split held out of pretraining
    # The report says how many of the episodes read each encoder was pretrained on (the other 2 are the test).
    assert payload["split"]["leak_check"] == ("test = the 2 episodes no compared encoder was pretrained on (of the 6 "
                                              "episodes read, pretrained on by psg: 4, lewm: 4)")
    assert payload["pair_stride"] == 2  # the checkpoints' frameskip
    cell = payload["results"]["single"]["state"]["psg"]
    assert {"linear", "mlp"} <= set(cell) and "r2" in cell["linear"]
    assert " / " in (out / "probes.md").read_text() and "| psg |" in proc.stdout
    assert (out / "probes.png").stat().st_size > 0


@pytest.mark.slow
def test_probe_cli_custom_targets_and_pair_stride(workdir):
    out = workdir / "probe_custom"
    run("lerobot-psg-probe", f"--encoders={workdir / 'psg'}", "--single=Q1=observation.state[0:1]",
        "--pair=Dq=d:observation.state;Act=action", "--pair_stride=2", "--mlp_steps=20", *dataset_args(workdir),
        f"--output_dir={out}")
    payload = json.loads((out / "probes.json").read_text())
    assert list(payload["results"]["single"]) == ["Q1"] and list(payload["results"]["pair"]) == ["Dq", "Act"]


def test_probe_cli_explains_a_bad_target_without_a_traceback(workdir):
    proc = run("lerobot-psg-probe", "--encoders=pixels:4", "--single=X=observation.nope", *dataset_args(workdir),
               f"--output_dir={workdir / 'bad'}", check=False)
    assert proc.returncode == 2
    tail = proc.stderr.split("error:")[-1]
    assert "observation.ee_pos" in tail and "Traceback" not in tail  # it lists the keys that exist


@pytest.mark.slow
def test_probe_cli_explains_an_encoder_that_cannot_load(workdir):
    broken = workdir / "broken"
    broken.mkdir(exist_ok=True)
    (broken / "config.json").write_text(json.dumps({"type": "act"}))
    (broken / "model.safetensors").write_bytes(b"")
    for spec, needle in ((str(broken), "not a psg_world_model"), (str(workdir / "missing"), "could not be built")):
        proc = run("lerobot-psg-probe", f"--encoders={spec}", *dataset_args(workdir),
                   f"--output_dir={workdir / 'bad'}", check=False)
        assert proc.returncode == 2 and needle in proc.stderr


def test_rollout_cli(workdir):
    out = workdir / "rollout"
    proc = run("lerobot-psg-rollout", f"--encoders=psg={workdir / 'psg'},lewm={workdir / 'lewm'}",
               "--num_segments=16", "--horizons=1,3,5", *dataset_args(workdir), f"--output_dir={out}")
    payload = json.loads((out / "rollout.json").read_text())
    for label in ("psg", "lewm"):
        r = payload["results"][label]
        assert set(r["mse"]) == {"1", "3", "5"} and len(r["mse_per_horizon"]) == 5 and r["num_segments"] == 16
        # The state read back from the predicted latents, on test episodes the probe was not fit on.
        readout = r["state_readout"]
        assert len(readout["mean_r"]["predicted"]) == 5 and readout["targets"]
        assert not set(readout["fit_episodes"]) & set(readout["scored_episodes"])
        assert set(readout["fit_episodes"]) | set(readout["scored_episodes"]) <= set(payload["split"]["test_episodes"])
    assert "h=5" in proc.stdout and (out / "rollout.png").is_file()
    assert "The state read from the rollout" in (out / "rollout.md").read_text()


@pytest.mark.slow
def test_rollout_cli_refuses_encoders_without_a_predictor(workdir):
    proc = run("lerobot-psg-rollout", "--encoders=pixels:4", *dataset_args(workdir),
               f"--output_dir={workdir / 'bad'}", check=False)
    assert proc.returncode == 2 and "predictor" in proc.stderr


def test_plan_cli_sweeps_epochs_fractions_and_seeds(workdir):
    out = workdir / "plan"
    proc = run("lerobot-psg-plan", f"--encoders=psg={workdir / 'psg'},pixels:8", "--env=planar_arm",
               "--epochs=1,2", "--data_fractions=0.5,1.0", "--seeds=0,1", "--chunk=2", "--planner.hidden=32",
               "--num_eval_episodes=4", "--max_steps=6", *dataset_args(workdir), f"--output_dir={out}")
    payload = json.loads((out / "plan.json").read_text())
    cell = payload["results"]["encoders"]["psg"]["0.5"]["2"]
    assert len(cell["success"]) == 2 and 0.0 <= cell["success_mean"] <= 1.0
    assert len(payload["goal_instances"]) == 4 and "random policy" in proc.stdout
    assert (out / "plan_vs_epochs.png").is_file() and (out / "plan_vs_data.png").is_file()
    # The closed loop shows its own progress: 2 encoders x 2 fractions x 2 seeds x 2 epoch counts x 4 goals.
    assert "GC-IDM goal episodes: 100%" in proc.stderr and "64/64" in proc.stderr


@pytest.mark.slow
def test_plan_cli_offline_only(workdir):
    out = workdir / "plan_offline"
    proc = run("lerobot-psg-plan", "--encoders=pixels:8", "--env=none", "--epochs=1", "--data_fractions=1.0",
               "--seeds=0", "--planner.hidden=16", *dataset_args(workdir), f"--output_dir={out}")
    assert "Held-out action MSE" in proc.stdout and "Success rate" not in proc.stdout


def test_evaluations_refuse_to_score_encoders_on_their_training_episodes(workdir):
    pretrain(workdir, "ds", "psg_all")  # every episode
    pretrain(workdir, "ds", "psg_first4", "--dataset.episodes=[0,1,2,3]")
    for script, extra in (("lerobot-psg-probe", ["--mlp_steps=5"]), ("lerobot-psg-rollout", ["--num_segments=4"]),
                          ("lerobot-psg-plan", ["--env=none", "--epochs=1", "--seeds=0", "--data_fractions=1.0"])):
        proc = run(script, f"--encoders={workdir / 'psg_all'}", *dataset_args(workdir), *extra,
                   f"--output_dir={workdir / 'leak'}", check=False)
        assert proc.returncode == 2, script
        assert "--dataset.eval_split" in proc.stderr and "Traceback" not in proc.stderr.split("error:")[-1]
    # A subset-pretrained encoder is tested on the episodes it never saw; a leak can be forced, and is reported.
    out = workdir / "subset"
    run("lerobot-psg-probe", f"--encoders={workdir / 'psg_first4'}", "--mlp_steps=5", *dataset_args(workdir),
        f"--output_dir={out}")
    assert json.loads((out / "probes.json").read_text())["split"]["test_episodes"] == [4, 5]
    out = workdir / "forced"
    run("lerobot-psg-probe", f"--encoders={workdir / 'psg_all'}", "--mlp_steps=5", "--allow_trained_episodes=true",
        *dataset_args(workdir), f"--output_dir={out}")
    assert "OVERRIDDEN" in (out / "probes.md").read_text()


def test_probe_reads_the_camera_the_encoder_was_pretrained_on(workdir):
    make_synthetic_dataset(workdir / "two_cams", num_episodes=4, length=40, extra_cameras=("side",))
    pretrain(workdir, "two_cams", "psg_side", "--policy.camera_key=observation.images.side",
             "--dataset.episodes=[0,1,2]")
    out = workdir / "side"
    run("lerobot-psg-probe", f"--encoders={workdir / 'psg_side'}", "--mlp_steps=5", f"--dataset.repo_id={REPO}",
        f"--dataset.root={workdir / 'two_cams'}", f"--output_dir={out}")
    payload = json.loads((out / "probes.json").read_text())
    assert payload["camera"] == "observation.images.side"  # not the dataset's first camera (top)
    run("lerobot-psg-probe", f"--encoders={workdir / 'psg_side'}", "--mlp_steps=5", f"--dataset.repo_id={REPO}",
        f"--dataset.root={workdir / 'two_cams'}", "--dataset.camera_key=observation.images.top",
        f"--output_dir={out}")
    assert json.loads((out / "probes.json").read_text())["camera"] == "observation.images.top"  # a flag wins
