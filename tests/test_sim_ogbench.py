"""OGBench cube: the goal-conditioned EnvConfig builds through LeRobot's make_env."""

import numpy as np
import pytest

pytest.importorskip("ogbench")


def test_ogbench_envconfig_make_env():
    import lerobot_psg  # noqa: F401
    from lerobot.envs.factory import make_env, make_env_config
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    cfg = make_env_config("ogbench_cube", task_ids="2", image_size=48, episode_length=3)
    envs = make_env(cfg, n_envs=1)
    assert list(envs["ogbench_cube"]) == [1]
    vec = envs["ogbench_cube"][1]
    obs, _ = vec.reset(seed=[1000])
    po = preprocess_observation(obs)
    assert po["observation.images.front"].shape == (1, 3, 48, 48)
    assert po["observation.images.goal"].shape == (1, 3, 48, 48)
    assert po["observation.state"].shape == (1, 7)
    assert not np.allclose(po["observation.images.front"].numpy(), po["observation.images.goal"].numpy())
    assert set(env_to_policy_features(cfg)) == {"action", "observation.state", "observation.images.front",
                                                "observation.images.goal"}
    assert "task2" in vec.call("task_description")[0]
    obs, r, term, trunc, info = vec.step(np.zeros((1, 5)))
    assert "is_success" in info
    vec.close()
