"""Fast ALOHA env, scripted experts, physics parity with the stock gym_aloha env, EnvConfig through make_env."""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("gym_aloha")

from lerobot_psg.sim import aloha as A  # noqa: E402
from lerobot_psg.sim import scripted as S  # noqa: E402


@pytest.mark.parametrize("task,seeds", [("transfer_cube", [0, 1, 2]), ("insertion", [0, 1])])
def test_scripted_success_without_rendering(task, seeds):
    ee = A.make_ee_env(task)
    env = A.FastAlohaEnv(task, obs_type="state")
    for seed in seeds:
        actions, _, _ = S.ee_pass(task, seed, 300, env=ee)
        max_r, first, _ = S.replay(actions, env, seed)
        assert max_r == 4, f"{task} seed {seed}: max reward {max_r}"
        assert 0 < first < 300


def test_ee_reset_holds_start_pose():
    """The mocap is placed where the weld holds START_ARM_POSE (the stock reset makes the arm retract)."""
    ee = A.make_ee_env("transfer_cube")
    ee.task.object_pose_value = A.object_pose("transfer_cube", 0)
    ts = ee.reset()
    q0 = ts.observation["qpos"].copy()
    for _ in range(10):
        ts = ee.step(np.concatenate([ts.observation["mocap_pose_left"], [A.GRIPPER_START],
                                     ts.observation["mocap_pose_right"], [A.GRIPPER_START]]))
    assert np.abs(ts.observation["qpos"][A.ARM_JOINT_IDX] - q0[A.ARM_JOINT_IDX]).max() < 0.02


def test_physics_parity_fast_vs_stock():
    """Same seed, same actions: the fast env and the stock gym env give the same joint trajectory."""
    import gymnasium as gym
    import gym_aloha  # noqa: F401

    actions, _, _ = S.ee_pass("transfer_cube", 3, 300)
    actions = actions[:15]  # the stock env costs ~0.3-0.5 s/step; the slow test below compares a full episode
    stock = gym.make("gym_aloha/AlohaTransferCube-v0", obs_type="pixels_agent_pos")
    fast = A.FastAlohaEnv("transfer_cube", cameras=("top",), image_size=64)
    o_s, _ = stock.reset(seed=3)
    o_f, _ = fast.reset(seed=3)
    np.testing.assert_array_equal(o_s["agent_pos"], o_f["agent_pos"])
    for a in actions:
        o_s, r_s, *_ = stock.step(a)
        o_f, r_f, *_ = fast.step(a)
        np.testing.assert_allclose(o_f["agent_pos"], o_s["agent_pos"], rtol=0, atol=1e-12)
        assert r_s == r_f
    assert o_s["pixels"]["top"].shape == (480, 640, 3) and o_f["pixels"]["top"].shape == (64, 64, 3)
    stock.close()


def test_fast_env_observation_layout():
    env = A.FastAlohaEnv("insertion", cameras=("top", "left_wrist"), image_size=(48, 64), include_proprio=True)
    obs, info = env.reset(seed=7)
    assert obs["pixels"]["top"].shape == (48, 64, 3) and obs["pixels"]["top"].dtype == np.uint8
    assert obs["pixels"]["left_wrist"].shape == (48, 64, 3)
    assert obs["agent_pos"].shape == (14,)
    for k, shp in A.PROPRIO_SHAPES.items():
        assert obs[k].shape == shp and info["proprio"][k].shape == shp
    assert env.observation_space.contains(obs)
    # tool points start in front of the arms, at the same height, mirrored in x
    ee = obs["ee_pos"].reshape(2, 3)
    assert ee[0, 0] < 0 < ee[1, 0] and abs(ee[0, 2] - ee[1, 2]) < 1e-6
    rot = obs["ee_rot6d"].reshape(2, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="valid"):
        A.FastAlohaEnv("transfer_cube", cameras=("nope",))


def test_envconfig_builds_through_make_env():
    import lerobot_psg  # noqa: F401  (registers aloha_fast)
    from lerobot.envs.factory import make_env, make_env_config
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    cfg = make_env_config("aloha_fast", task="AlohaInsertion-v0", image_size=64, episode_length=5)
    assert cfg.gym_id == "lerobot_psg/AlohaInsertion-v0"
    envs = make_env(cfg, n_envs=1)
    vec = envs["aloha_fast"][0]
    obs, _ = vec.reset(seed=[1000])
    po = preprocess_observation(obs)
    assert po["observation.images.top"].shape == (1, 3, 64, 64)
    assert po["observation.state"].shape == (1, 14)
    assert vec.call("_max_episode_steps")[0] == 5
    feats = env_to_policy_features(cfg)
    assert feats["observation.images.top"].shape == (3, 64, 64)
    obs, r, term, trunc, info = vec.step(np.zeros((1, 14)))
    assert "is_success" in info
    vec.close()


def test_plugin_import_stays_light():
    code = (
        "import sys, lerobot_psg; "
        "heavy=[m for m in ('gym_aloha','mujoco','dm_control','ogbench','gymnasium_robotics') if m in sys.modules]; "
        "from lerobot.envs.configs import EnvConfig; "
        "assert 'aloha_fast' in EnvConfig.get_known_choices() and 'ogbench_cube' in EnvConfig.get_known_choices(); "
        "print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


@pytest.mark.slow
@pytest.mark.parametrize("task,seed", [("transfer_cube", 5), ("insertion", 6)])
def test_scripted_actions_succeed_in_stock_env(task, seed):
    """A full scripted episode replayed through the stock gym_aloha env (slow: 3 renders at 640x480 per step):
    it succeeds, and its joint trajectory (contacts included) equals the fast env's."""
    import gymnasium as gym
    import gym_aloha  # noqa: F401

    actions, _, _ = S.ee_pass(task, seed, 300)
    gid = {"transfer_cube": "gym_aloha/AlohaTransferCube-v0", "insertion": "gym_aloha/AlohaInsertion-v0"}[task]
    env = gym.make(gid, obs_type="pixels_agent_pos", max_episode_steps=300)
    fast = A.FastAlohaEnv(task, obs_type="state")
    env.reset(seed=seed)
    fast.reset(seed=seed)
    success = False
    for a in actions:
        o, _, term, trunc, info = env.step(a)
        o_f, *_ = fast.step(a)
        np.testing.assert_allclose(o_f["agent_pos"], o["agent_pos"], rtol=0, atol=1e-12)
        success |= bool(info["is_success"])
        if term or trunc:
            break
    assert success
