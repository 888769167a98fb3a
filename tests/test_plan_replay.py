"""The replay goal protocol on OGBench cube (LeWM's and the paper's) and the oracles that check it: instances are a
held-out frame and the same demonstration's frame k steps later, setting the recorded simulator state reproduces the
recorded frame, the demonstration's own actions reach the goal again, and lerobot-psg-plan runs the oracles on them."""

import json
import subprocess
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import cli
from lerobot_psg.evaluation.goal_envs import check_sim_state, replay_instances


def test_replay_goals_are_k_steps_later_on_a_held_out_episode():
    episode = np.repeat([0, 1, 2, 3], [30, 12, 40, 8])  # frames in dataset order
    test_ids = [1, 2, 3]
    pairs = replay_instances(episode, test_ids, goal_offset=10, num=500, seed=0)
    # every start of a held-out episode with a frame 10 steps later in it, once: 2 + 30 of them (episode 3 is short)
    assert len(pairs) == 2 + 30 and len(set(pairs)) == len(pairs)
    for t, g in pairs:
        assert g == t + 10 and episode[t] == episode[g] and episode[t] in test_ids
    again = replay_instances(episode, test_ids, goal_offset=10, num=5, seed=0)
    assert again == replay_instances(episode, test_ids, goal_offset=10, num=5, seed=0)  # seeded
    assert again != replay_instances(episode, test_ids, goal_offset=10, num=5, seed=1)
    cube = np.zeros((len(episode), 3))
    cube[np.flatnonzero(episode == 2)[20:], 0] = 0.1  # the cube of episode 2 moves 0.1 m at its frame 20
    moving = replay_instances(episode, test_ids, 10, 500, 0, cube_pos=cube, min_cube_move=0.05)
    assert sorted(t - 42 for t, _ in moving) == list(range(10, 20))  # the starts whose goal is after the move
    with pytest.raises(ValueError, match="lower --goal_offset"):
        replay_instances(episode, [3], goal_offset=10, num=5, seed=0)


def test_under_replay_gcidm_trains_on_goals_no_further_than_the_eval_goal():
    from lerobot_psg.evaluation.gcidm import PlannerTraining
    from lerobot_psg.evaluation.plan_cli import PlanConfig, resolve_protocol

    replay = resolve_protocol(PlanConfig(), "ogbench_cube")
    assert (replay.protocol, replay.goal_offset, replay.max_steps) == ("replay", 25, 50)
    assert replay.planner.max_goal_offset == 25
    assert resolve_protocol(PlanConfig(goal_offset=10), "ogbench_cube").planner.max_goal_offset == 10
    own = resolve_protocol(PlanConfig(planner=PlannerTraining(max_goal_offset=40)), "ogbench_cube")
    assert own.planner.max_goal_offset == 40  # a bound of the user's own is kept
    assert resolve_protocol(PlanConfig(protocol="full_task"), "ogbench_cube").planner.max_goal_offset is None


def test_replay_refuses_a_dataset_without_the_simulator_state():
    table = SimpleNamespace(features={"observation.images.front": {}, "action": {}}, root="data/old")
    with pytest.raises(ValueError, match="sim.qpos, sim.qvel.*--protocol=full_task"):
        check_sim_state(table)


@pytest.fixture(scope="module")
def cube_demos(tmp_path_factory):
    """Three short play episodes of OGBench cube with lossless frames (so a rendering compares exactly)."""
    pytest.importorskip("ogbench")
    from lerobot_psg.sim.record import record_dataset

    root = tmp_path_factory.mktemp("replay") / "og"
    record_dataset("ogbench_cube", 3, root, image_size=32, episode_length=60, video=False, progress=False,
                   require_success=False)
    return root


def _table(root):
    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table

    return load_frame_table(DatasetArgs(repo_id="local/ogbench_cube", root=str(root)))


def _recorded_frames(table, rows):
    from lerobot_psg.evaluation.dataset import iterate_images

    batch = next(iterate_images(table, "local/ogbench_cube", np.asarray(rows), batch_size=len(rows)))
    return (batch.permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)


@pytest.mark.slow
def test_setting_the_recorded_state_reproduces_the_recorded_frame(cube_demos):
    from lerobot_psg.evaluation.closed_loop import run_episode
    from lerobot_psg.evaluation.goal_envs import ogbench_replay_episodes
    from lerobot_psg.evaluation.oracles import DemoPolicy
    from lerobot_psg.sim.features import SIM_STATE_FEATURES

    table = _table(cube_demos)
    for key, names in SIM_STATE_FEATURES.items():
        assert table.features[key]["shape"] == [len(names)], key
    episodes = list(ogbench_replay_episodes(table, table.episode_ids(), 4, goal_offset=10, seed=0))
    assert len(episodes) == 4
    state = table.column("observation.state")
    cube = table.column("observation.object_pos")
    for ep in episodes:
        t, g = ep.meta["start_row"], ep.meta["goal_row"]
        assert g == t + 10 and ep.meta["goal_frame"] == ep.meta["start_frame"] + 10
        image, goal = ep.reset()
        start_rec, goal_rec = _recorded_frames(table, [t, g])
        # The rendered start and goal are the recorded frames, up to a few edge pixels: OGBench renders after
        # mj_step, whose body poses lag the recorded qpos by one 2 ms physics substep (measured: at most 3.4% of the
        # pixels of a 32x32 frame differ, joint angles and cube position equal).
        for live, rec in ((image, start_rec), (goal, goal_rec)):
            assert live.shape == rec.shape
            assert (np.abs(live.astype(int) - rec).max(-1) > 0).mean() < 0.1
        info = ep.state()
        np.testing.assert_allclose(info["proprio/joint_pos"], state[t, :6], atol=1e-5)
        np.testing.assert_allclose(info["privileged/block_0_pos"], cube[t], atol=1e-6)
        np.testing.assert_allclose(info["privileged/target_block_pos"], cube[g], atol=1e-6)  # the goal's cube pose
        assert ep.meta["solved_at_start"] == (np.linalg.norm(cube[g] - cube[t]) <= 0.04)
    # the demonstration's own actions from the reproduced start reach its goal frame again
    runs = [run_episode(DemoPolicy(), ep, max_steps=20) for ep in episodes]
    assert all(r["success"] for r in runs), runs


@pytest.mark.slow
def test_plan_cli_runs_the_oracles_on_replay_instances(cube_demos, tmp_path):
    out = tmp_path / "plan"
    proc = subprocess.run(
        [cli("lerobot-psg-plan"), "--planners=expert,demo,gcidm_state,gcidm,random", "--encoders=pixels:8",
         "--dataset.repo_id=local/ogbench_cube", f"--dataset.root={cube_demos}", "--num_eval_episodes=3",
         "--goal_offset=10", "--seeds=0", "--epochs=1", "--data_fractions=1.0", "--planner.hidden=16",
         "--test_fraction=0.34", f"--output_dir={out}"],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((out / "plan.json").read_text())
    assert report["env"] == "ogbench_cube"  # told by the recording
    protocol = report["protocol"]
    assert protocol["name"] == "replay" and protocol["goal_offset"] == 10 and protocol["max_steps"] == 20
    test_episodes = set(report["split"]["test_episodes"])
    assert len(report["instances"]) == 3
    for inst in report["instances"]:
        assert inst["episode"] in test_episodes and inst["goal_frame"] == inst["start_frame"] + 10
    results = report["results"]
    for key in ("expert", "demo"):
        assert len(results[key]["runs"][0]) == 3 and 0.0 <= results[key]["mean"] <= 1.0
    assert results["demo"]["mean"] == 1.0
    assert 0.0 <= results["random_policy"]["mean"] <= 1.0
    assert results["gcidm_state"]["1.0"]["1"]["ms_per_step_mean"] > 0
    assert results["encoders"]["pixels:8"]["1.0"]["1"]["success_mean"] is not None
    md = (out / "plan.md").read_text()
    assert "Protocol `replay`" in md and "| scripted expert |" in md and "| true state (ceiling) |" in md


def test_the_oracles_alone_can_hold_out_the_episodes_eval_split_will(monkeypatch):
    """With no encoder to read the held-out episodes from, --held_out_last tests on the episodes LeRobot's
    --dataset.eval_split holds out: per task, the last ceil(n_task x fraction)."""
    from lerobot_psg.evaluation import held_out

    table = SimpleNamespace(episode_ids=lambda: np.arange(10), root="/nowhere")
    monkeypatch.setattr(held_out, "episode_tasks", lambda root, repo_id: {})  # one task
    last = held_out.held_out_split([], table, "local/x", 0.2, seed=3, last=True)
    assert last.test.tolist() == [8, 9] and last.train.tolist() == list(range(8)) and "holds out" in last.leak_check
    seeded = held_out.held_out_split([], table, "local/x", 0.2, seed=3)
    assert len(seeded.test) == 2 and "seeded" in seeded.leak_check
    # Tasks dealt in turn (OGBench's task demos: task 1 + seed % 5): each task's last episodes, as LeRobot's split.
    tasks = {e: f"task {e % 3}" for e in range(10)}  # 4, 3 and 3 episodes
    train, test = held_out.eval_split_episodes(np.arange(10), 0.25, tasks)
    assert test.tolist() == [7, 8, 9] and train.tolist() == list(range(7))
    assert held_out.eval_split_episodes(np.arange(10), 0.5, tasks)[1].tolist() == [4, 5, 6, 7, 8, 9]
    with pytest.raises(ValueError, match="record more episodes per task"):
        held_out.eval_split_episodes(np.arange(3), 0.25, {0: "a", 1: "b", 2: "c"})
