"""The main example on an existing LeRobot dataset (issue 30, section 3): `examples/aloha_transfer_cube.py
--dataset.root=...` skips the recording, pretrains the encoder and trains the policy on that dataset, and evaluates
where an env fits. The dataset is laid out as the Hub's lerobot/aloha_sim_transfer_cube_human is: episodes at 50 fps,
observation.images.top as MP4 video, a 14-D observation.state and action named {"motors": ["left_waist", ...]}, a
next.done flag, no observation.environment_state and no meta/psg_recording.json (small frames here, for speed; the
Hub's are 480x640, which `make_hub_layout_dataset(..., hw=(480, 640))` writes too).

The dataset says nothing of which state entries are joints: the pretraining must read LeRobot's ALOHA layout default
(the 12 arm joints, the grippers left out). The refusals run the real driver too: a state the example cannot read
joints from, and the labelled preset on a dataset without the label."""

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lerobot_psg.dataset_layout import (DatasetLayoutError, aloha_joint_indices, camera_for, feature_names,
                                        image_hw, joint_indices_for)

REPO = Path(__file__).resolve().parent.parent
DRIVER = REPO / "examples" / "aloha_transfer_cube.py"
ALOHA_JOINTS = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]
# The Hub's lerobot/aloha_sim_* info.json names (LeRobot's ALOHA order: the left arm, then the right).
HUB_MOTORS = [f"{side}_{joint}" for side in ("left", "right") for joint in
              ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")]
HUB_TASK = "Pick up the cube with the right arm and transfer it to the left arm."


def make_hub_layout_dataset(root: Path, num_episodes: int = 3, length: int = 60, hw: tuple[int, int] = (48, 64),
                            names=None, repo_id: str = "lerobot/aloha_sim_transfer_cube_human", seed: int = 0,
                            use_videos: bool = True, task: str = HUB_TASK, done_flag: bool = True) -> Path:
    """A LeRobotDataset laid out as lerobot/aloha_sim_transfer_cube_human: a top camera drawing two blocks whose
    places follow the arms' waists and grippers (so the frames carry the state), 14-D state and action (the
    commanded next state) and next.done, at 50 fps. `names` replaces the state's and action's names (default: the
    Hub's)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w = hw
    motors = {"motors": list(names or HUB_MOTORS)}
    features = {
        "observation.images.top": {"dtype": "video" if use_videos else "image", "shape": (h, w, 3),
                                   "names": ["height", "width", "channel"]},
        "observation.state": {"dtype": "float32", "shape": (14,), "names": motors},
        "action": {"dtype": "float32", "shape": (14,), "names": motors},
    }
    if done_flag:  # the Hub's: true on an episode's last frame
        features["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
    ds = LeRobotDataset.create(repo_id=repo_id, fps=50, features=features, root=root, robot_type="aloha",
                               use_videos=use_videos)
    rng = np.random.default_rng(seed)
    for _ in range(num_episodes):
        q = rng.uniform(-0.5, 0.5, size=14).astype(np.float32)
        for t in range(length):
            target = (q + rng.normal(0.0, 0.05, size=14)).clip(-1, 1).astype(np.float32)
            image = np.full((h, w, 3), 90, np.uint8)
            for arm, colour in ((0, (220, 60, 60)), (7, (60, 60, 220))):  # a block per arm
                y = int((q[arm] + 1) / 2 * (h - 8))
                x = int((q[arm + 6] + 1) / 2 * (w - 8))
                image[y:y + 8, x:x + 8] = colour
            frame = {"observation.images.top": image, "observation.state": q.copy(), "action": target, "task": task}
            if done_flag:
                frame["next.done"] = np.array([t == length - 1])
            ds.add_frame(frame)
            q = (q + 0.5 * (target - q)).astype(np.float32)
        ds.save_episode()
    ds.finalize()
    return root


def run_driver(*args: str, timeout: float = 3600, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(DRIVER), *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, env=None if env is None else {**os.environ, **env})


@pytest.fixture(scope="module")
def hub_layout(tmp_path_factory) -> Path:
    return make_hub_layout_dataset(tmp_path_factory.mktemp("own") / "aloha_sim_transfer_cube_human")


def test_the_dataset_is_laid_out_as_the_hubs(hub_layout):
    info = json.loads((hub_layout / "meta" / "info.json").read_text())
    assert info["fps"] == 50 and info["total_episodes"] == 3
    assert info["features"]["observation.images.top"]["dtype"] == "video"
    assert list(hub_layout.glob("videos/observation.images.top/*/*.mp4"))  # the video code path, not PNG frames
    assert info["features"]["observation.state"]["shape"] == [14]
    assert info["features"]["observation.state"]["names"] == {"motors": HUB_MOTORS}
    assert "observation.environment_state" not in info["features"]
    assert not (hub_layout / "meta" / "psg_recording.json").exists()  # no project metadata to lean on


@pytest.fixture(scope="module")
def paper_run(hub_layout, tmp_path_factory):
    """The paper's protocol (label-free: the encoder fine-tuned jointly, the head reads two frames) on the dataset,
    a few steps of each stage, one eval episode."""
    out = tmp_path_factory.mktemp("own_run") / "paper"
    result = run_driver("--config", "paper", "--dataset.repo_id=lerobot/aloha_sim_transfer_cube_human",
                        f"--dataset.root={hub_layout}", "--out", str(out), "--pretrain_steps", "2",
                        "--train_steps", "2", "--eval_episodes", "1")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return out, result.stdout


def test_the_example_trains_and_evaluates_on_it(hub_layout, paper_run):
    out, stdout = paper_run
    assert "[record]" not in stdout  # the dataset replaces the recording
    assert f"joint indices of observation.state (Delta q): {ALOHA_JOINTS}, from LeRobot's ALOHA layout" in stdout
    wm = json.loads((out / "world_model/checkpoints/last/pretrained_model/config.json").read_text())
    assert wm["joint_indices"] == ALOHA_JOINTS and wm["camera_key"] == "observation.images.top"
    ckpt = out / "policy/checkpoints/last/pretrained_model"
    assert (ckpt / "model.safetensors").is_file()
    # ALOHA layout, a sim camera, frames of 48x64: aloha_fast at that size, on the task the dataset's text names.
    assert "evaluating on aloha_fast (AlohaTransferCube-v0, top camera at 48x64" in stdout
    eval_cmd = next(line for line in stdout.splitlines() if line.startswith("[eval] ") and "lerobot-eval" in line)
    assert "--env.observation_height=48" in eval_cmd and "--env.observation_width=64" in eval_cmd
    summary = json.loads((out / "summary.json").read_text())
    assert summary["eval_episodes"] == 1 and summary["checkpoint"] == str(ckpt)
    assert summary["dataset"]["root"] == str(hub_layout.resolve())
    assert set(summary["seconds"]) == {"pretrain", "train", "eval"}


# The Hub layout's next.done is boolean: lerobot-psg-encode writes each column in its feature's dtype (it once wrote
# every one as float32, which LeRobot refused).


def test_a_frozen_preset_encodes_the_dataset_and_trains_on_it(hub_layout, paper_run, tmp_path):
    """frozen_labelfree with --readout cls_pixels (the preset's readout is cls): the dataset is encoded with the
    thumbnail and the head is trained to read it."""
    out = tmp_path / "frozen"
    result = run_driver("--config", "frozen_labelfree", f"--dataset.root={hub_layout}", "--out", str(out),
                        f"--encoder_path={paper_run[0] / 'world_model'}", "--train_steps", "2",
                        "--eval_episodes", "0", "--readout", "cls_pixels")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    stored = json.loads((out / "data_encoded" / "meta" / "psg_encoded.json").read_text())
    assert (stored["visual_readout"], stored["thumbnail_size"]) == ("cls_pixels", 32)
    config = json.loads((out / "policy/checkpoints/last/pretrained_model/config.json").read_text())
    assert config["readout"]["type"] == "cls_pixels"
    assert json.loads((out / "summary.json").read_text())["readout"] == "cls_pixels"
    source = json.loads((hub_layout / "meta" / "info.json").read_text())["features"]
    encoded = json.loads((out / "data_encoded" / "meta" / "info.json").read_text())["features"]
    assert source["next.done"]["dtype"] == "bool" and encoded["next.done"]["dtype"] == "bool"
    assert (out / "policy/checkpoints/last/pretrained_model/model.safetensors").is_file()
    assert "no evaluation (--eval_episodes 0)" in result.stdout and "Trained policy (not evaluated)" in result.stdout
    # The same --out with the preset's own readout would reuse that encoding and head: refused, nothing touched.
    before = (out / "data_encoded" / "meta" / "psg_encoded.json").read_text()
    again = run_driver("--config", "frozen_labelfree", f"--dataset.root={hub_layout}", "--out", str(out),
                       f"--encoder_path={paper_run[0] / 'world_model'}", "--train_steps", "2", "--eval_episodes", "0")
    assert again.returncode != 0
    assert "[encode]" in again.stderr and "--visual_readout=cls_pixels" in again.stderr and "--out" in again.stderr
    assert (out / "data_encoded" / "meta" / "psg_encoded.json").read_text() == before


def test_readout_is_refused_for_a_preset_that_fine_tunes_the_encoder(tmp_path):
    result = run_driver("--config", "paper", "--readout", "cls_pixels", "--out", str(tmp_path / "run"))
    assert result.returncode != 0
    assert "--config paper trains the encoder with the head" in result.stderr
    assert "--policy.readout.type" in result.stderr
    assert not (tmp_path / "run" / "world_model").exists()


def test_a_state_without_known_joints_is_refused_naming_the_flag(tmp_path):
    root = make_hub_layout_dataset(tmp_path / "unnamed", num_episodes=1, length=30, use_videos=False,
                                   names=[f"motor_{i}" for i in range(14)], repo_id="local/unnamed")
    out = tmp_path / "run"
    result = run_driver("--config", "paper", f"--dataset.root={root}", "--out", str(out), timeout=1800)
    assert result.returncode != 0
    assert "does not say which entries of observation.state are joint angles" in result.stderr
    assert "--policy.joint_indices=[" in result.stderr and "0=motor_0" in result.stderr
    assert not (out / "world_model").exists()  # refused before any stage ran


def test_the_labelled_preset_is_refused_on_a_dataset_without_the_label(hub_layout, tmp_path):
    # A repo id alone: read from LeRobot's local cache ($HF_LEROBOT_HOME/<repo_id>; offline, as the tests run).
    cache = tmp_path / "hf_lerobot"
    (cache / "lerobot").mkdir(parents=True)
    (cache / "lerobot" / "aloha_sim_transfer_cube_human").symlink_to(hub_layout)
    result = run_driver("--config", "cpu", "--dataset.repo_id=lerobot/aloha_sim_transfer_cube_human", "--out",
                        str(tmp_path / "run"), timeout=1800, env={"HF_LEROBOT_HOME": str(cache)})
    assert f"at {cache}/lerobot/aloha_sim_transfer_cube_human" in result.stdout  # found in the cache, opened
    assert result.returncode != 0
    assert "learns from observation.environment_state" in result.stderr
    for preset in ("paper", "frozen_labelfree", "finetune_te"):  # the label-free presets, by name and file
        assert f"--config {preset} (configs/policy/aloha_transfer_cube_{preset}.json)" in result.stderr
    assert not (tmp_path / "run" / "world_model").exists()


def test_the_recorder_writes_the_hub_layout(tmp_path):
    """lerobot-psg-record --hub_layout, the documented 50-episode run's dataset: the same layout, nothing more."""
    from lerobot_psg.sim.record import record_dataset

    root = record_dataset("aloha_transfer_cube", 1, tmp_path / "rec", image_size=(48, 64), episode_length=20,
                          require_success=False, progress=False, hub_layout=True)
    info = json.loads((root / "meta" / "info.json").read_text())
    assert set(info["features"]) - {"timestamp", "frame_index", "episode_index", "index", "task_index"} == {
        "observation.images.top", "observation.state", "action", "next.done"}
    assert info["features"]["observation.state"]["names"] == {"motors": HUB_MOTORS} and info["fps"] == 50
    assert list(root.glob("videos/observation.images.top/*/*.mp4"))
    assert not (root / "meta" / "psg_recording.json").exists()
    with pytest.raises(ValueError, match="no observation.environment_state"):
        record_dataset("aloha_transfer_cube", 1, tmp_path / "x", hub_layout=True, env_state=True)


def test_a_hub_layout_recording_has_the_hubs_400_frame_episodes_unless_told():
    """The Hub's lerobot/aloha_sim_* episodes are 400 frames at 50 fps; the recorder's own ALOHA episodes are 300."""
    from lerobot_psg.sim.features import ENV_SPECS
    from lerobot_psg.sim.record import default_episode_length

    assert default_episode_length("aloha_transfer_cube", hub_layout=True) == 400
    assert default_episode_length("aloha_transfer_cube") == ENV_SPECS["aloha_transfer_cube"].episode_length == 300


# --- what the layout says, without a run ------------------------------------------------------------------------
def state(names, n=14):
    return {"dtype": "float32", "shape": [n], "names": names}


@pytest.mark.parametrize("names", [
    {"motors": HUB_MOTORS},  # the Hub's lerobot/aloha_sim_* info.json
    [HUB_MOTORS],  # LeRobot's ALOHA conversion scripts
    HUB_MOTORS,  # a plain list (LeRobot's own recordings)
])
def test_the_aloha_layout_is_read_from_every_spelling_of_its_names(names):
    assert aloha_joint_indices(state(names)) == ALOHA_JOINTS


def test_the_recorders_names_and_the_right_arm_first_are_aloha_too():
    from lerobot_psg.sim.features import ALOHA_ARM_JOINT_IDX, ALOHA_STATE_NAMES

    assert aloha_joint_indices(state(ALOHA_STATE_NAMES)) == ALOHA_ARM_JOINT_IDX
    right_first = HUB_MOTORS[7:] + HUB_MOTORS[:7]
    assert aloha_joint_indices(state(right_first)) == ALOHA_JOINTS


@pytest.mark.parametrize("feature", [
    state(None), state([f"motor_{i}" for i in range(14)]), state(HUB_MOTORS[:7], n=7),
    state(HUB_MOTORS[:13] + ["left_gripper"]),  # a name twice, none for the right gripper
])
def test_anything_else_is_not_the_aloha_layout(feature):
    assert aloha_joint_indices(feature) is None


def test_the_recordings_joint_indices_come_first():
    features = {"observation.state": state({"motors": HUB_MOTORS})}
    assert joint_indices_for(features, {"joint_indices": [0, 1]}, "d") == ([0, 1], "meta/psg_recording.json")
    with pytest.raises(DatasetLayoutError, match="has no observation.state"):
        joint_indices_for({}, {}, "d")
    assert feature_names(state(None)) is None


def test_the_camera_is_top_else_the_only_one_else_the_flag():
    top, wrist = "observation.images.top", "observation.images.left_wrist"
    assert camera_for([wrist, top], {}, None, "d") == top
    assert camera_for([wrist], {}, None, "d") == wrist
    assert camera_for([wrist, top], {}, "left_wrist", "d") == wrist
    with pytest.raises(DatasetLayoutError, match="--camera=<one of cam_high, cam_low>"):
        camera_for(["observation.images.cam_high", "observation.images.cam_low"], {}, None, "d")
    with pytest.raises(DatasetLayoutError, match="has no observation.images.front"):
        camera_for([top], {}, "front", "d")
    assert image_hw({"shape": [480, 640, 3], "names": ["height", "width", "channel"]}) == (480, 640)
    assert image_hw({"shape": [3, 480, 640], "names": ["channels", "height", "width"]}) == (480, 640)


def driver():
    import importlib.util

    spec = importlib.util.spec_from_file_location("aloha_transfer_cube_own_dataset", DRIVER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def own(hw=(480, 640), camera="top", names=None, tasks=(HUB_TASK,), recording=None):
    cam = f"observation.images.{camera}"
    return SimpleNamespace(repo_id="d", root=Path("/nonexistent"), tasks=list(tasks), recording=recording or {},
                           features={cam: {"shape": [*hw, 3], "names": ["height", "width", "channel"]},
                                     "observation.state": state({"motors": names or HUB_MOTORS}),
                                     "action": state({"motors": names or HUB_MOTORS})})


def test_the_env_that_fits_the_dataset():
    example = driver()
    preset = example.load_preset("paper")
    # The Hub's 480x640 top frames: LeRobot's stock env (it renders them), on the task the dataset's text names.
    evals, note = example.dataset_evals(preset, own(), "observation.images.top", "auto", False)
    assert [stage for stage, _ in evals] == ["eval"] and "--env.type=aloha" in evals[0][1]
    assert "--env.task=AlohaTransferCube-v0" in evals[0][1] and "stock aloha" in note
    # Cheap-shaded 480x640 frames (the recording says so), or asked for: aloha_fast at the frames' size.
    for evals, _ in (example.dataset_evals(preset, own(recording={"cheap_shading": True}), "observation.images.top",
                                           "auto", False),
                     example.dataset_evals(preset, own(), "observation.images.top", "aloha_fast", False)):
        assert "--env.type=aloha_fast" in evals[0][1] and "--env.observation_height=480" in evals[0][1]
    insertion = own(hw=(96, 128), tasks=("Insert the peg into the socket.",))
    evals, _ = example.dataset_evals(preset, insertion, "observation.images.top", "auto", True)
    assert "--env.task=AlohaInsertion-v0" in evals[0][1] and "--env.observation_width=128" in evals[0][1]
    assert [stage for stage, _ in evals] == ["eval", "eval_stock"]
    # None fits: a real robot's camera, a state in another layout, or the stock env asked for at another size.
    for dataset, camera, choice, reason in (
            (own(camera="cam_high"), "observation.images.cam_high", "auto", "not one the ALOHA sim renders"),
            (own(names=[f"m{i}" for i in range(14)]), "observation.images.top", "auto", "not LeRobot's ALOHA layout"),
            (own(hw=(96, 128)), "observation.images.top", "aloha", "renders only 480x640"),
            (own(), "observation.images.top", "none", "--eval_env none")):
        evals, note = example.dataset_evals(preset, dataset, camera, choice, False)
        assert evals == [] and reason in note, note
