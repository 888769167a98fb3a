"""Recorder: tiny datasets of every env load with LeRobotDataset and yield the declared shapes."""

import json

import numpy as np
import pytest
import torch

from lerobot_psg.sim.features import ENV_SPECS, JOINT_INDICES, PAIR_TARGETS, PROBE_TARGETS, dataset_features
from lerobot_psg.sim.record import main, record_dataset


def _load(root, repo_id):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root, video_backend="pyav")


def _check_shapes(ds, env, hw, cameras):
    feats = dataset_features(env, hw, cameras)
    item = ds[len(ds) // 2]
    for key, ft in feats.items():
        shape = tuple(item[key].shape)
        if ft["dtype"] == "video":
            assert shape == (3, *hw), (key, shape)
            assert 0.0 <= float(item[key].min()) and float(item[key].max()) <= 1.0
        else:  # LeRobot returns 1-element features as 0-d tensors
            assert shape == tuple(ft["shape"]) or (shape == () and tuple(ft["shape"]) == (1,)), (key, shape)
    assert isinstance(item["task"], str) and item["task"]
    return item


@pytest.fixture(scope="module")
def tiny_aloha(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim") / "tc"
    return record_dataset("aloha_transfer_cube", 2, root, image_size=64, episode_length=250)


def test_tiny_aloha_dataset(tiny_aloha):
    ds = _load(tiny_aloha, "local/aloha_transfer_cube")
    assert ds.num_episodes == 2 and len(ds) == 500 and ds.fps == 50
    item = _check_shapes(ds, "aloha_transfer_cube", (64, 64), ("top",))
    meta = json.loads((tiny_aloha / "meta" / "psg_recording.json").read_text())
    assert meta["success_rate"] == 1.0 and meta["seeds"] == [0, 1]
    # observation.state is gym_aloha's agent_pos; the gripper key repeats its gripper entries
    np.testing.assert_allclose(item["observation.gripper"].numpy(), item["observation.state"].numpy()[[6, 13]])
    # actions lead the state: at the next frame the arm is close to the commanded joint targets
    nxt = ds[len(ds) // 2 + 1]
    err = (nxt["observation.state"] - item["action"]).numpy()[JOINT_INDICES["aloha_transfer_cube"]]
    assert np.abs(err).max() < 0.15


def test_probe_targets_point_at_dataset_keys():
    for env, groups in {**PROBE_TARGETS, **PAIR_TARGETS}.items():
        feats = dataset_features(env, (8, 8), ENV_SPECS[env].cameras[:1], env_state=True)
        for group, (key, idx, *_) in groups.items():
            assert key in feats, (env, group, key)
            if idx is not None:
                assert max(idx) < feats[key]["shape"][0]
    for env, idx in JOINT_INDICES.items():
        assert idx and max(idx) < len(ENV_SPECS[env].state_names)


def test_refuses_existing_root_and_lists_valid_names(tiny_aloha, tmp_path):
    with pytest.raises(FileExistsError):
        record_dataset("aloha_transfer_cube", 1, tiny_aloha)
    with pytest.raises(ValueError, match="aloha_insertion"):
        record_dataset("aloha_nope", 1, tmp_path / "x")
    with pytest.raises(ValueError, match="left_wrist"):
        record_dataset("aloha_transfer_cube", 1, tmp_path / "y", cameras=("nope",))
    with pytest.raises(SystemExit):
        main(["--env=nope", f"--root={tmp_path / 'z'}"])


def test_keep_failed_truncated_fixture(tmp_path):
    root = record_dataset("aloha_insertion", 1, tmp_path / "ins", image_size=32, episode_length=40,
                          require_success=False, progress=False)
    ds = _load(root, "local/aloha_insertion")
    assert ds.num_episodes == 1 and len(ds) == 40
    assert json.loads((root / "meta" / "psg_recording.json").read_text())["success_rate"] == 0.0


def test_fetch_dataset_via_cli(tmp_path):
    pytest.importorskip("gymnasium_robotics")
    root = tmp_path / "fetch"
    main(["--env=fetch_pick_place", "--num_episodes=2", f"--root={root}", "--image_size=48",
          "--cameras=front,gripper_camera_rgb"])
    ds = _load(root, "local/fetch_pick_place")
    assert ds.num_episodes == 2 and ds.fps == 25
    _check_shapes(ds, "fetch_pick_place", (48, 48), ("front", "gripper_camera_rgb"))


def test_ogbench_task_dataset(tmp_path):
    pytest.importorskip("ogbench")
    root = record_dataset("ogbench_cube_task", 1, tmp_path / "og", image_size=48, cameras="front", seed_start=3,
                          progress=False)
    ds = _load(root, "local/ogbench_cube_task")
    assert ds.num_episodes == 1 and ds.fps == 20
    item = _check_shapes(ds, "ogbench_cube_task", (48, 48), ("front",))
    assert "task4" in item["task"]
    yaw = float(item["observation.ee_yaw"])
    np.testing.assert_allclose(item["observation.ee_yaw_cs"].numpy(), [np.cos(yaw), np.sin(yaw)], atol=1e-5)


def test_crashed_episode_is_never_written(tmp_path, monkeypatch):
    pytest.importorskip("gymnasium_robotics")
    from lerobot_psg.sim import record as R

    real = R.generate_episode

    def flaky(env, seed, *args, **kwargs):
        if seed == 1:
            raise RuntimeError("simulated crash")
        return real(env, seed, *args, **kwargs)

    monkeypatch.setattr(R, "generate_episode", flaky)
    root = R.record_dataset("fetch_pick_place", 2, tmp_path / "f", image_size=32, progress=False)
    meta = json.loads((root / "meta" / "psg_recording.json").read_text())
    assert meta["seeds"] == [0, 2] and meta["failed_seeds"] == [1] and "simulated crash" in meta["errors"]["1"]
    ds = _load(root, "local/fetch_pick_place")
    assert ds.num_episodes == 2 and len(ds) == 100


def test_the_object_pose_is_recorded_only_when_asked(tiny_aloha, tmp_path):
    from lerobot_psg.sim.aloha import object_pose

    # By default not: stock policies (ACT) read observation.environment_state whenever a dataset has it.
    assert "observation.environment_state" not in _load(tiny_aloha, "local/aloha_transfer_cube").features
    root = record_dataset("aloha_transfer_cube", 1, tmp_path / "es", image_size=32, episode_length=20,
                          require_success=False, env_state=True, progress=False)
    ds = _load(root, "local/aloha_transfer_cube")
    # It is the cube's free-joint pose; at reset, where the env put it.
    np.testing.assert_allclose(ds[0]["observation.environment_state"].numpy()[:2],
                               object_pose("transfer_cube", 0)[:2], atol=1e-4)
    with pytest.raises(ValueError, match="drop --env_state"):
        record_dataset("fetch_pick_place", 1, tmp_path / "f", env_state=True)


def test_the_recording_carries_its_own_facts(tiny_aloha):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
    from lerobot_psg.recording_meta import read_recording_meta

    facts = read_recording_meta(tiny_aloha)
    assert facts["joint_indices"] == JOINT_INDICES["aloha_transfer_cube"]
    assert facts["default_camera"] == "observation.images.top"
    # psg_world_model takes its defaults from there; an explicit flag wins.
    meta = LeRobotDatasetMetadata("local/aloha_transfer_cube", root=tiny_aloha)
    base = dict(model_size="tiny", frameskip=2, sigreg_num_proj=16, device="cpu")
    policy = make_policy(PSGWorldModelConfig(**base), ds_meta=meta)
    assert policy.config.joint_indices == JOINT_INDICES["aloha_transfer_cube"]
    assert policy.model.cfg.joint_dim == 12 and policy.config.camera_key == "observation.images.top"
    policy = make_policy(PSGWorldModelConfig(**base, joint_indices=[0, 1]), ds_meta=meta)
    assert policy.model.cfg.joint_dim == 2


def test_lossless_recording_stores_the_env_frames_exactly(tmp_path):
    """--video=false: images instead of AV1 video, so the frames a policy trains on are the env's renders (lossy
    video shifted a visual cube estimate by a factor of two, docs/history.md section 10)."""
    import numpy as np
    import torch

    from lerobot_psg.evaluation.dataset import DatasetArgs, iterate_images, load_frame_table
    from lerobot_psg.sim.record import generate_episode, main

    root = tmp_path / "lossless"
    main(["--env=aloha_transfer_cube", "--num_episodes=1", f"--root={root}", "--image_size=48x64",
          "--episode_length=20", "--keep_failed", "--video=false"])
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.top"]["dtype"] == "image"
    assert json.loads((root / "meta" / "psg_recording.json").read_text())["video"] is False
    table = load_frame_table(DatasetArgs(repo_id="local/aloha_transfer_cube", root=root))
    stored = torch.cat(list(iterate_images(table, "local/aloha_transfer_cube")))
    live = generate_episode("aloha_transfer_cube", 0, ("top",), (48, 64), episode_length=20)
    live = torch.as_tensor(np.asarray(live["frames"]["observation.images.top"])).permute(0, 3, 1, 2).float() / 255
    assert stored.shape == live.shape
    assert torch.allclose(stored.float(), live, atol=1e-6)


def test_frames_rendered_larger_are_area_averaged_to_the_image_size(tmp_path):
    """--render_size: the cameras are rendered at that size and averaged down (the stock env's 480x640 frames as the
    policy sees them, docs/history.md section 12); the recording says so and the eval renders the same way."""
    import numpy as np

    from lerobot_psg.recording_meta import recorded_render_flags
    from lerobot_psg.sim.aloha import FastAlohaEnv, area_downsample
    from lerobot_psg.sim.record import main

    root = tmp_path / "rendered_large"
    main(["--env=aloha_transfer_cube", "--num_episodes=1", f"--root={root}", "--image_size=32x48",
          "--render_size=96x144", "--episode_length=5", "--keep_failed", "--video=false"])
    assert json.loads((root / "meta" / "psg_recording.json").read_text())["render_hw"] == [96, 144]
    assert recorded_render_flags(root) == ["--env.render_height=96", "--env.render_width=144"]

    large = FastAlohaEnv("transfer_cube", image_size=(96, 144))
    small = FastAlohaEnv("transfer_cube", image_size=(32, 48), render_size=(96, 144))
    big, got = large.reset(seed=0)[0]["pixels"]["top"], small.reset(seed=0)[0]["pixels"]["top"]
    assert got.shape == (32, 48, 3) and got.dtype == np.uint8
    # 3x3 blocks averaged: the exact mean of each block, rounded
    expected = big.reshape(32, 3, 48, 3, 3).astype(np.float64).mean(axis=(1, 3))
    assert np.abs(got.astype(np.float64) - expected).max() <= 0.5 + 1e-6
    assert np.array_equal(area_downsample(big, (32, 48)), got)
    direct = FastAlohaEnv("transfer_cube", image_size=(32, 48)).reset(seed=0)[0]["pixels"]["top"]
    assert not np.array_equal(direct, got)  # rendering small is not the same picture


def test_a_render_size_smaller_than_the_image_or_off_aloha_is_refused(tmp_path):
    from lerobot_psg.sim.aloha import FastAlohaEnv
    from lerobot_psg.sim.env_configs import AlohaFastEnvConfig
    from lerobot_psg.sim.record import record_dataset

    with pytest.raises(ValueError, match="smaller than image_size 72x96"):
        record_dataset("aloha_transfer_cube", 1, tmp_path / "a", image_size=(72, 96), render_size="48x64")
    with pytest.raises(ValueError, match="drop --render_size"):
        record_dataset("ogbench_cube", 1, tmp_path / "b", image_size=64, render_size="480x640")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(ValueError, match="smaller than image_size"):
        FastAlohaEnv("transfer_cube", image_size=(72, 96), render_size=(48, 64))
    with pytest.raises(ValueError, match="render_height and --env.render_width"):
        AlohaFastEnvConfig(render_height=480)
    assert AlohaFastEnvConfig(render_height=480, render_width=640).gym_kwargs["render_size"] == (480, 640)


def test_an_interrupted_recording_resumes_from_the_episodes_it_kept(tmp_path, monkeypatch, capsys):
    """A killed recording loses no generated episode: `--resume` loads the kept ones and generates only the rest,
    and the dataset equals one recorded in a single go. Without `--resume`, or with other settings, it is refused."""
    from lerobot_psg.sim import record as R

    real, calls = R.generate_episode, []

    def generate(env, seed, *args, **kwargs):
        calls.append(seed)
        if interrupt_at == seed:
            raise KeyboardInterrupt  # a Ctrl-C; a SIGKILL leaves the same kept files
        return real(env, seed, *args, **kwargs)

    monkeypatch.setattr(R, "generate_episode", generate)
    flags = ["--env=aloha_transfer_cube", "--num_episodes=3", "--image_size=32x32", "--episode_length=20",
             "--keep_failed", "--video=false"]
    root, kept = tmp_path / "tc", tmp_path / "tc.episodes"
    interrupt_at = 2
    with pytest.raises(KeyboardInterrupt):
        R.main([*flags, f"--root={root}"])
    assert not root.exists()
    assert sorted(p.name for p in kept.glob("seed_*.json")) == ["seed_0000.json", "seed_0001.json"]

    for extra, said in (([], "--resume"), (["--resume", "--image_size=48x64"], "image_hw")):
        with pytest.raises(SystemExit) as e:
            R.main([*flags, f"--root={root}", *extra])
        assert e.value.code == 2 and said in capsys.readouterr().err
    assert not root.exists() and len(list(kept.glob("seed_*.json"))) == 2  # nothing lost by a refusal

    interrupt_at, calls[:] = None, []
    R.main([*flags, f"--root={root}", "--resume"])
    assert calls == [2] and not kept.exists()
    assert "resuming: 2 episode(s)" in capsys.readouterr().out
    meta = json.loads((root / "meta" / "psg_recording.json").read_text())
    assert meta["seeds"] == [0, 1, 2] and meta["resumed_episodes"] == 2

    R.main([*flags, f"--root={tmp_path / 'fresh'}"])
    resumed, fresh = _load(root, "local/aloha_transfer_cube"), _load(tmp_path / "fresh", "local/aloha_transfer_cube")
    assert len(resumed) == len(fresh) == 60
    for i in range(len(fresh)):
        for key in ("observation.images.top", "observation.state", "action", "episode_index", "frame_index"):
            assert torch.equal(resumed[i][key], fresh[i][key]), (i, key)


def test_libero_goal_without_the_extra_names_the_fix(tmp_path, monkeypatch, capsys):
    """Where the libero extra is missing (here: hf-libero, or, where it is installed, as if its asset wheels were not),
    lerobot-psg-record --env=libero_goal says how to install it, before anything is written. --task is LIBERO's."""
    from lerobot_psg.sim import libero_offline

    monkeypatch.setattr(libero_offline, "ASSET_PACKAGE", "no_such_asset_package")
    with pytest.raises(SystemExit) as e:
        main(["--env=libero_goal", "--task=all", f"--root={tmp_path / 'lib'}"])
    assert e.value.code == 2 and 'pip install -e ".[libero]"' in capsys.readouterr().err
    assert not (tmp_path / "lib").exists()
    with pytest.raises(ValueError, match="takes no --task"):
        record_dataset("aloha_transfer_cube", 1, tmp_path / "tc", task="all")
