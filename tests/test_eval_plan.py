"""GC-IDM on frozen latents: it trains on hindsight goals and, closed loop, beats a random policy."""


import numpy as np
import pytest
import torch

from lerobot_psg.evaluation.action_chunks import normalize
from lerobot_psg.evaluation.closed_loop import GCIDMPolicy, RandomPolicy, success_rate
from lerobot_psg.evaluation.dataset import DatasetArgs, iterate_images, load_frame_table
from lerobot_psg.evaluation.encoders import build_encoder, embed_all
from lerobot_psg.evaluation.gcidm import GCIDM, PlannerData, PlannerTraining, make_planner, sample_goals, train_gcidm
from lerobot_psg.evaluation.goal_envs import planar_arm_episodes
from lerobot_psg.evaluation.split import split_episodes
from lerobot_psg.evaluation.planar_arm_data import record_planar_arm_dataset

def test_goals_are_later_frames_of_the_same_demonstration():
    t = np.array([0, 5, 9, 10, 18])
    last = np.array([9, 9, 9, 19, 19])
    for seed in range(20):
        g = sample_goals(t[t < last], last[t < last], np.random.default_rng(seed), None)
        assert (g > t[t < last]).all() and (g <= last[t < last]).all()
        g = sample_goals(t[t < last], last[t < last], np.random.default_rng(seed), 2)
        assert (g - t[t < last] <= 2).all()


def test_gcidm_starts_goal_blind_because_adaln_zero_is_zero_initialized():
    model = GCIDM(8, 4, hidden=32)
    z = torch.randn(5, 8)
    torch.testing.assert_close(model(z, torch.randn(5, 8)), model(z, torch.randn(5, 8)))


@pytest.fixture(scope="module")
def goal_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("planar_goals") / "ds"
    record_planar_arm_dataset(root, num_episodes=20, length=40, hw=(48, 64), seed=0)
    return root


def test_gcidm_beats_a_random_policy_in_closed_loop(goal_dataset):
    table = load_frame_table(DatasetArgs(repo_id="local/planar_arm_goals", root=str(goal_dataset)))
    encoder = build_encoder("pixels:24")
    latents = embed_all([encoder], iterate_images(table, "local/planar_arm_goals"), len(table))[encoder.label]
    mean, std = table.action_mean_std("action")
    raw = table.column("action")
    data = PlannerData(latents, normalize(raw, mean, std), table.episode, chunk=1)
    train, test = split_episodes(table.episode_ids(), 0.2, seed=0)
    cfg = PlannerTraining(hidden=256, max_goal_offset=8)
    snapshots = train_gcidm(data, train, [30], cfg, seed=0)
    planner = make_planner(data, cfg, snapshots[30])
    episodes = list(planar_arm_episodes(table, test, 30, goal_offset=8, tolerance=0.1, seed=0,
                                        min_goal_distance=0.5))
    ours, runs = success_rate(GCIDMPolicy(encoder, planner, mean, std, chunk=1), episodes, max_steps=20)
    floor, _ = success_rate(RandomPolicy(mean, std, raw.min(0), raw.max(0), chunk=1, seed=0), episodes, max_steps=20)
    assert len(runs) == 30
    assert ours > floor + 0.2, (ours, floor)


def test_a_simulator_blow_up_is_a_failed_episode_not_a_crash():
    from lerobot_psg.evaluation.closed_loop import EpisodeAborted, run_episode
    from lerobot_psg.evaluation.goal_envs import GoalEpisode

    image = np.zeros((4, 4, 3), np.uint8)

    def step(action):
        raise EpisodeAborted("physics diverged")

    policy = RandomPolicy(np.zeros(2), np.ones(2), -np.ones(2), np.ones(2), chunk=3)
    run = run_episode(policy, GoalEpisode("boom", lambda: (image, image), step), max_steps=10)
    assert run["success"] is False and "physics" in run["aborted"]


@pytest.mark.slow
@pytest.mark.parametrize("env", ["ogbench_cube", "aloha_transfer_cube"])
def test_sim_goal_instances_run_closed_loop(env, monkeypatch):
    """The MuJoCo adapters: a goal image of the camera's size, raw actions in, a success flag out."""
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from lerobot_psg.evaluation.closed_loop import run_episode
    from lerobot_psg.evaluation.goal_envs import aloha_episodes, ogbench_episodes

    if env == "ogbench_cube":
        episodes, dim = list(ogbench_episodes("observation.images.front", (64, 64), 2, 1000)), 5
    else:
        episodes, dim = list(aloha_episodes("transfer_cube", "observation.images.top", (48, 64), 1, 1000)), 14
    image, goal = episodes[0].reset()
    assert image.shape == goal.shape and image.dtype == np.uint8 and image.shape[-1] == 3
    policy = RandomPolicy(np.zeros(dim), 0.1 * np.ones(dim), -np.ones(dim), np.ones(dim), chunk=5)
    for ep in episodes:
        run = run_episode(policy, ep, max_steps=10)
        assert run["steps"] <= 10 and isinstance(run["success"], bool)


def test_a_killed_plan_run_resumes_from_its_finished_cells(goal_dataset, tmp_path, monkeypatch):
    """lerobot-psg-plan killed after its first cells: the same command runs only the cells left and reports what an
    uninterrupted run reports; its cell cache is gone once the report is written."""
    import lerobot_psg.evaluation.plan_cli as plan_cli

    def config(out):
        return plan_cli.PlanConfig(
            encoders="pixels:8", dataset=DatasetArgs(repo_id="local/planar_arm_goals", root=str(goal_dataset)),
            env="planar_arm", planners="gcidm", epochs="1,2", data_fractions="0.5,1.0", seeds="0,1", chunk=2,
            num_eval_episodes=3, max_steps=6, goal_offset=8, output_dir=str(out))

    whole = plan_cli.plan(config(tmp_path / "whole"))
    assert not (tmp_path / "whole" / "cells").exists()

    real = plan_cli.timed_success_rate
    calls = []

    def killed_after(n):
        def timed(*args, **kwargs):
            if len(calls) == n:
                raise KeyboardInterrupt("killed")
            calls.append(1)
            return real(*args, **kwargs)
        return timed

    # 2 random-floor seeds, then 2 epochs per GC-IDM cell: dies inside the second GC-IDM cell
    monkeypatch.setattr(plan_cli, "timed_success_rate", killed_after(5))
    with pytest.raises(KeyboardInterrupt):
        plan_cli.plan(config(tmp_path / "resumed"))
    assert len(list((tmp_path / "resumed" / "cells").glob("gcidm*.json"))) == 1
    calls.clear()
    monkeypatch.setattr(plan_cli, "timed_success_rate", killed_after(10 ** 6))
    resumed = plan_cli.plan(config(tmp_path / "resumed"))
    assert len(calls) == 2 * 2 * 2 - 2  # the 3 GC-IDM cells left, 2 snapshots each; the floor's 2 were stored
    for got, want in ((resumed["encoders"], whole["encoders"]),):
        for frac, cell in want["pixels:8"].items():
            for epoch, m in cell.items():
                assert got["pixels:8"][frac][epoch]["success"] == m["success"]
                np.testing.assert_allclose(got["pixels:8"][frac][epoch]["offline_mse"], m["offline_mse"], rtol=1e-6)
    assert resumed["random_policy"]["success"] == whole["random_policy"]["success"]
    assert not (tmp_path / "resumed" / "cells").exists()


def test_plan_cells_of_another_configuration_are_not_reused(tmp_path):
    from lerobot_psg.evaluation.cell_cache import CellCache

    first = CellCache(tmp_path / "cells", {"epochs": "5"})
    assert first.get_or_run("gcidm/psg/1.0/seed0", lambda: {"5": 0.5}) == {"5": 0.5}
    assert CellCache(tmp_path / "cells", {"epochs": "5"}).get_or_run("gcidm/psg/1.0/seed0", lambda: 1 / 0) == {"5": 0.5}
    other = CellCache(tmp_path / "cells", {"epochs": "5,25"})
    assert other.resumed == [] and other.get_or_run("gcidm/psg/1.0/seed0", lambda: {"5": 0.25}) == {"5": 0.25}
