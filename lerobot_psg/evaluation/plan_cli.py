"""`lerobot-psg-plan`: goal-conditioned planning on frozen latents (paper Table 3 and its figure), GC-IDM and CEM.

    lerobot-psg-plan --encoders=psg=<ckpt>,lewm=<ckpt> --dataset.repo_id=<repo> --dataset.root=<folder> \
        --env=ogbench_cube --epochs=5,10,25,100 --data_fractions=0.05,0.25,0.5,1.0 --seeds=0,1,2 \
        --num_eval_episodes=200 --planners=gcidm,cem --output_dir=outputs/plan

GC-IDM: for every encoder x data fraction x seed one planner is trained (constant LR, snapshots at each epoch count)
and each snapshot is run closed loop on the same goal instances. CEM (LeWM's planner, evaluation/cem.py) needs no
training: it plans over each checkpoint's own predictor, once per seed, on the same instances. A random policy on
the same instances is the floor. Every closed-loop run also records its planning wall time per env step.

On ogbench_cube the default protocol is LeWM's and the paper's replay (--protocol=replay): start = the recorded
simulator state of a held-out demonstration's frame t, goal = its frame t + --goal_offset (25), budget 2 x that; the
whole-task protocol (random arm pose, OGBench task goal, 200 steps) is --protocol=full_task. The oracles
(evaluation/oracles.py) run on the same instances: --planners=expert (OGBench's scripted expert, the harness check),
demo (the demonstration's own actions), gcidm_state (GC-IDM on the simulator state, the planner's ceiling); they need
no encoder:

    lerobot-psg-plan --planners=expert,demo,random --dataset.repo_id=<repo> --dataset.root=<folder> --env=ogbench_cube

A killed run resumes: every finished cell (a planner x seed, a CEM or random run x seed) is kept in
``<output_dir>/cells/`` (evaluation/cell_cache.py), and the same command loads those and runs only the rest.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from tqdm import tqdm

from lerobot_psg.evaluation.action_chunks import normalize
from lerobot_psg.evaluation.cell_cache import CellCache, checkpoint_identity
from lerobot_psg.evaluation.cem import CEMPlanner, CEMSettings
from lerobot_psg.evaluation.closed_loop import CEMPolicy, GCIDMPolicy, RandomPolicy, timed_success_rate
from lerobot_psg.evaluation.common_cli import parse_floats, parse_ints, run_main, setup, split_list
from lerobot_psg.evaluation.dataset import DatasetArgs, iterate_images, load_frame_table
from lerobot_psg.evaluation.encoders import build_encoders, embed_all
from lerobot_psg.evaluation.gcidm import PlannerData, PlannerTraining, make_planner, offline_action_mse, train_gcidm
from lerobot_psg.evaluation.goal_envs import (ENV_CHOICES, REPLAY_GOAL_OFFSET, aloha_episodes, detect_env,
                                              ogbench_episodes, ogbench_replay_episodes, planar_arm_episodes,
                                              without_images)
from lerobot_psg.evaluation.oracles import STATE_KEYS, DemoPolicy, ExpertPolicy, StateGCIDMPolicy
from lerobot_psg.evaluation.report import line_plot, markdown_table, write_json
from lerobot_psg.evaluation.held_out import held_out_split, resolve_camera
from lerobot_psg.evaluation.split import subsample_episodes

logger = logging.getLogger(__name__)

# The planners on the encoders' latents: what an encoder comparison runs (benchmarks/study.py reads this tuple as
# "every planner the CLI offers", so the oracles are kept apart).
PLANNER_CHOICES = ("gcidm", "cem")
LATENT_PLANNERS = PLANNER_CHOICES
SIM_PLANNERS = ("expert", "demo", "gcidm_state")  # read the simulator state (evaluation/oracles.py)
ORACLE_CHOICES = (*SIM_PLANNERS, "random")  # the oracles and the floor, accepted by --planners too
PROTOCOLS = ("auto", "replay", "full_task")
REPLAY_INSTANCES = 200  # the paper's and LeWM's number of goal instances (--num_eval_episodes default under replay)


@dataclass
class PlanConfig:
    encoders: str = ""  # comma-separated encoder specs (see lerobot_psg.evaluation.encoders)
    dataset: DatasetArgs = field(default_factory=DatasetArgs)
    output_dir: str = "outputs/plan"
    env: str = "auto"  # planar_arm | aloha_transfer_cube | aloha_insertion | ogbench_cube | none (offline only)
    epochs: str = "5,10,25,100"
    data_fractions: str = "1.0,0.25"  # fractions of the training episodes
    seeds: str = "0,1,2"  # planner seeds (mean +- std over them)
    # comma-separated: gcidm (trained GC-IDM), cem (CEM over the checkpoint's predictor); the oracles expert
    # (OGBench's scripted expert), demo (the demonstration's actions), gcidm_state (GC-IDM on the simulator state);
    # random (the floor, run with every other planner anyway)
    planners: str = "gcidm"
    chunk: int = 5  # GC-IDM: actions predicted per planner call
    # GC-IDM and the random floor: actions run before re-planning; None: the whole chunk (CEM: --cem.receding_horizon)
    execute: int | None = None
    planner: PlannerTraining = field(default_factory=PlannerTraining)
    cem: CEMSettings = field(default_factory=CEMSettings)  # CEM's own options (--cem.samples=..., see cem.py)
    # ogbench_cube: replay (LeWM's / the paper's: start and goal from a held-out demonstration, goal_offset steps
    # apart) or full_task (a whole OGBench task from a random arm pose); auto: replay on ogbench_cube and planar_arm,
    # full_task on the ALOHA envs (the only protocol they have)
    protocol: str = "auto"
    num_eval_episodes: int | None = None  # goal instances; None: 200 under replay on ogbench_cube, else 50
    max_steps: int | None = None  # env steps per goal-reaching episode; None: 2 x goal_offset under replay, else 200
    eval_seed_start: int = 1000  # sim envs: eval seeds, disjoint from the demo seeds (0..999)
    # goal frames after the start. None: 25 under replay on ogbench_cube (LeWM's goal_offset_steps), the episode's
    # last frame on planar_arm
    goal_offset: int | None = None
    min_cube_move: float = 0.0  # ogbench_cube replay: only instances whose cube moves at least this far (m)
    tolerance: float = 0.1  # planar_arm: success when every joint is within this many rad of the goal
    min_goal_distance: float = 0.5  # planar_arm: only start/goal pairs at least this far apart (rad)
    test_fraction: float = 0.2  # held-out episodes (offline MSE; planar_arm start/goal pairs)
    split_seed: int = 0
    # With no encoder pretrained on the dataset (the oracles alone): test on its last test_fraction of episodes, those
    # --dataset.eval_split holds out of a pretraining, instead of a seeded split: the oracles then run on the very
    # instances the encoders pretrained that way are tested on.
    held_out_last: bool = False
    # Test on episodes an encoder was pretrained on anyway (refused by default; written into the report).
    allow_trained_episodes: bool = False
    batch_size: int = 64
    device: str = "cpu"
    timm_image_size: int = 224


def resolve_protocol(cfg: PlanConfig, env: str) -> PlanConfig:
    """cfg with the protocol and its defaults filled in (goal offset, budget, number of instances)."""
    if cfg.protocol not in PROTOCOLS:
        raise ValueError(f"--protocol={cfg.protocol!r}: choose one of {', '.join(PROTOCOLS)}")
    protocol = cfg.protocol
    if env == "none":
        protocol = "none"
    elif protocol == "auto":
        protocol = "full_task" if env.startswith("aloha_") else "replay"
    elif protocol == "replay" and env.startswith("aloha_"):
        raise ValueError(f"--protocol=replay needs the recorded simulator state, which the {env} recordings do not "
                         "have; use --protocol=full_task (or auto) there")
    elif protocol == "full_task" and env == "planar_arm":
        raise ValueError("planar_arm has no task of its own: its start and goal come from held-out episodes "
                         "(--protocol=replay, or auto)")
    og_replay = env == "ogbench_cube" and protocol == "replay"
    goal_offset = cfg.goal_offset if cfg.goal_offset is not None or not og_replay else REPLAY_GOAL_OFFSET
    max_steps = cfg.max_steps if cfg.max_steps is not None else (2 * goal_offset if og_replay else 200)
    n = cfg.num_eval_episodes if cfg.num_eval_episodes is not None else (REPLAY_INSTANCES if og_replay else 50)
    if max_steps < 1 or n < 1:
        raise ValueError(f"--max_steps={max_steps} and --num_eval_episodes={n} must be at least 1")
    planner = cfg.planner
    if og_replay and planner.max_goal_offset is None:
        # GC-IDM as its source trains it: hindsight goals no further ahead than the goals it is asked to reach
        # (unbounded, most training goals of a 200-step demo lie far beyond the 25-step eval goal).
        planner = replace(planner, max_goal_offset=goal_offset)
    return replace(cfg, protocol=protocol, goal_offset=goal_offset, max_steps=max_steps, num_eval_episodes=n,
                   planner=planner)


def check_planners(planners: list[str], env: str, protocol: str) -> None:
    sim = [p for p in planners if p in SIM_PLANNERS]
    if sim and env != "ogbench_cube":
        raise ValueError(f"--planners={','.join(sim)} read the simulator state, which only --env=ogbench_cube "
                         f"gives here (env is {env}); drop them from --planners")
    replay_only = [p for p in sim if p != "expert"]
    if replay_only and protocol != "replay":
        raise ValueError(f"--planners={','.join(replay_only)} need a recorded goal state (--protocol=replay); "
                         "under --protocol=full_task only expert and the latent planners run")


def goal_episodes(cfg: PlanConfig, env: str, table, test_ids) -> list:
    hw = table.features[table.camera_key]["shape"][:2]
    if env == "ogbench_cube" and cfg.protocol == "replay":
        from lerobot_psg.recording_meta import read_recording_meta

        gen = ogbench_replay_episodes(table, test_ids, cfg.num_eval_episodes, cfg.goal_offset, cfg.split_seed,
                                      cfg.min_cube_move,
                                      read_recording_meta(table.root).get("cheap_shading", True) is not False)
    elif env == "planar_arm":
        gen = planar_arm_episodes(table, test_ids, cfg.num_eval_episodes, cfg.goal_offset, cfg.tolerance,
                                  cfg.split_seed, cfg.min_goal_distance)
    elif env.startswith("aloha_"):
        gen = aloha_episodes(env.removeprefix("aloha_"), table.camera_key, hw, cfg.num_eval_episodes,
                             cfg.eval_seed_start)
    elif env == "ogbench_cube":
        gen = ogbench_episodes(table.camera_key, hw, cfg.num_eval_episodes, cfg.eval_seed_start)
    else:
        raise ValueError(f"unknown env {env!r}; choose one of {ENV_CHOICES}")
    return list(tqdm(gen, total=cfg.num_eval_episodes, desc="goal instances", unit="goal"))


def _mean_std(values: list[float]) -> tuple[float, float]:
    return float(np.mean(values)), float(np.std(values))


def parse_planners(value: str) -> list[str]:
    planners = list(dict.fromkeys(split_list(value)))
    unknown = [p for p in planners if p not in PLANNER_CHOICES + ORACLE_CHOICES]
    if not planners or unknown:
        raise ValueError(f"--planners={value!r}: choose one or more of "
                         f"{', '.join(PLANNER_CHOICES + ORACLE_CHOICES)}, comma-separated "
                         "(e.g. --planners=gcidm,cem, or --planners=expert,random for the oracles alone)")
    return planners


def check_cem_encoders(encoders, action_dim: int) -> None:
    """CEM plans over a checkpoint's own predictor: at least one compared encoder must have one, trained on actions
    of this dataset's size."""
    with_wm = [e for e in encoders if e.world_model is not None]
    if not with_wm:
        raise ValueError("--planners includes cem, which plans over a world model's predictor, but none of --encoders "
                         "is a psg_world_model checkpoint; add one (psg=<ckpt>,lewm=<ckpt>) or drop cem from "
                         "--planners")
    for e in with_wm:
        if e.world_model.cfg.action_dim != action_dim:
            raise ValueError(f"{e.label} was trained on {e.world_model.cfg.action_dim}-dim actions, the dataset has "
                             f"{action_dim}: plan with it on the dataset it was trained on")


def cem_results(cfg: PlanConfig, encoders, episodes, actions: np.ndarray, mean: np.ndarray, std: np.ndarray,
                seeds: list[int], cache: CellCache | None = None) -> dict:
    """Per encoder: CEM's success and planning ms per env step for each seed (the sampling seed), mean and std.
    Encoders without a predictor get a `skipped` reason instead."""
    out: dict = {}
    runs = [e for e in encoders if e.world_model is not None]
    bar = tqdm(total=len(runs) * len(seeds) * len(episodes), desc="CEM goal episodes", unit="episode")
    for enc in encoders:
        wm = enc.world_model
        if wm is None:
            out[enc.label] = {"skipped": "no predictor (not a psg_world_model checkpoint)"}
            continue
        f = wm.cfg.frameskip
        history = cfg.cem.resolved_history(wm.cfg.context_frames)
        # One chunk is f env actions in time order (world_model/window.py), so per-dimension statistics tile f times.
        action_std, low, high = (np.tile(v, f) for v in (actions.std(0), actions.min(0), actions.max(0)))
        cell: dict = {"success": [], "ms_per_step": [], "frameskip": f, "history": history}
        for s in seeds:
            def run(s=s):
                planner = CEMPlanner(wm, cfg.cem, action_std, low, high, seed=s, device=cfg.device)
                policy = CEMPolicy(enc, planner, mean, std, history, cfg.device)
                return timed_success_rate(policy, _counted(episodes, bar), cfg.max_steps)[:2]

            rate, ms = _cell(cache, f"cem/{enc.label}/seed{s}", run, ((bar, len(episodes)),))
            cell["success"].append(rate)
            cell["ms_per_step"].append(ms)
        cell["success_mean"], cell["success_std"] = _mean_std(cell["success"])
        cell["ms_per_step_mean"], cell["ms_per_step_std"] = _mean_std(cell["ms_per_step"])
        out[enc.label] = cell
    bar.close()
    return out


def _cell(cache: CellCache | None, name: str, run, bars: tuple = ()):
    """`run()`, or the finished cell's stored result; then each (bar, steps) in `bars` moves on by the steps the run
    would have counted."""
    if cache is None:
        return run()
    computed = []
    value = cache.get_or_run(name, lambda: computed.append(1) or run())
    if not computed:
        for bar, steps in bars:
            bar.update(steps)
    return value


def _counted(episodes, bar):
    for ep in episodes:
        yield ep
        bar.update(1)


def plan(cfg: PlanConfig) -> dict:
    setup(cfg.split_seed)
    planners = parse_planners(cfg.planners)
    epochs, fractions, seeds = parse_ints(cfg.epochs), parse_floats(cfg.data_fractions), parse_ints(cfg.seeds)
    if not epochs or min(epochs) < 1 or not seeds or not fractions:
        raise ValueError("--epochs, --data_fractions and --seeds need at least one value each (epochs >= 1)")
    if "cem" in planners:
        cfg.cem.validate()
    table = load_frame_table(cfg.dataset)
    env = detect_env(cfg.dataset.repo_id, str(table.root), table.features) if cfg.env == "auto" else cfg.env
    if env not in ENV_CHOICES:
        raise ValueError(f"unknown env {env!r}; choose one of {ENV_CHOICES}")
    if "cem" in planners and env == "none":
        raise ValueError("CEM has no offline metric, it is scored closed loop only: pass --env=<one of "
                         f"{', '.join(c for c in ENV_CHOICES if c != 'none')}> or drop cem from --planners")
    cfg = resolve_protocol(cfg, env)
    check_planners(planners, env, cfg.protocol)
    # The compared encoders also choose the test episodes (the leak guard), so they are built whenever given; the
    # oracles alone need none.
    latent = any(p in LATENT_PLANNERS for p in planners)
    encoders = (build_encoders(split_list(cfg.encoders), device=cfg.device, timm_image_size=cfg.timm_image_size,
                               seed=cfg.split_seed) if latent or split_list(cfg.encoders) else [])
    table = resolve_camera(table, encoders, cfg.dataset.camera_key)
    split = held_out_split(encoders, table, cfg.dataset.repo_id, cfg.test_fraction, cfg.split_seed,
                           cfg.allow_trained_episodes, last=cfg.held_out_last)
    train_ids, test_ids = split.train, split.test
    logger.info("camera %s, %d train / %d test episodes (%s)", table.camera_key, len(train_ids), len(test_ids),
                split.leak_check)
    mean, std = table.action_mean_std("action")
    raw_actions = table.column("action")
    actions = normalize(raw_actions, mean, std)
    if "cem" in planners:
        check_cem_encoders(encoders, actions.shape[1])
    latents = (embed_all(encoders, iterate_images(table, cfg.dataset.repo_id, batch_size=cfg.batch_size),
                         len(table), cfg.device) if latent else {})
    episodes = goal_episodes(cfg, env, table, test_ids) if env != "none" else []
    out = Path(cfg.output_dir)
    cache = CellCache(out / "cells", {
        "config": {k: (vars(v) if hasattr(v, "__dataclass_fields__") else v) for k, v in vars(cfg).items()
                   if k != "output_dir"},
        "checkpoints": {e.label: checkpoint_identity(e.spec) for e in encoders}})

    results: dict = {"random_policy": {}, "encoders": {}}
    with without_images(episodes):  # the floor and the oracles never look at the image
        if episodes:
            rates, times = [], []
            for s in seeds:
                def run(s=s):
                    rp = RandomPolicy(mean, std, raw_actions.min(0), raw_actions.max(0), cfg.chunk, seed=s)
                    return timed_success_rate(rp, episodes, cfg.max_steps, cfg.execute)[:2]

                rate, ms = _cell(cache, f"random/seed{s}", run)
                rates.append(rate)
                times.append(ms)
            results["random_policy"] = {"success": rates, "mean": float(np.mean(rates)),
                                        "std": float(np.std(rates)), "ms_per_step": times}
        if "expert" in planners:
            results["expert"] = oracle_results(lambda s: ExpertPolicy(seed=s), episodes, cfg.max_steps, seeds,
                                               cache, "expert")
        if "demo" in planners:  # deterministic: one run
            results["demo"] = oracle_results(lambda s: DemoPolicy(), episodes, cfg.max_steps, seeds[:1], cache,
                                             "demo")
        if "gcidm_state" in planners:
            states = np.concatenate([table.column(k) for k in STATE_KEYS], axis=1)
            truth = SimpleNamespace(label="true_state")
            results["gcidm_state"] = gcidm_results(
                cfg, [truth], {truth.label: states}, actions, table.episode, train_ids, test_ids, episodes, mean,
                std, epochs, fractions, seeds,
                make_policy=lambda enc, planner: StateGCIDMPolicy(planner, states, mean, std, cfg.chunk, cfg.device),
                cache=cache, name="gcidm_state")[truth.label]
    if "gcidm" in planners:
        results["encoders"] = gcidm_results(cfg, encoders, latents, actions, table.episode, train_ids, test_ids,
                                            episodes, mean, std, epochs, fractions, seeds, cache=cache)
    if "cem" in planners:
        results["cem"] = cem_results(cfg, encoders, episodes, actions, mean, std, seeds, cache)

    facts = protocol_facts(cfg, env, episodes)
    write_json(out / "plan.json", {
        "config": {**vars(cfg), "dataset": vars(cfg.dataset), "planner": vars(cfg.planner), "cem": vars(cfg.cem)},
        "env": env, "protocol": facts, "planners": planners,
        "encoders": {e.label: e.spec for e in encoders},
        "split": {"train_episodes": train_ids.tolist(), "test_episodes": test_ids.tolist(),
                  "leak_check": split.leak_check}, "camera": table.camera_key,
        "goal_instances": [ep.name for ep in episodes], "instances": [ep.meta for ep in episodes],
        "results": results})
    md = render_markdown(results, env, epochs, fractions, seeds, len(episodes), cfg, planners, facts)
    (out / "plan.md").write_text(md)
    written = [out / "plan.json", out / "plan.md"]
    if "gcidm" in planners:
        write_plots(results, epochs, fractions, out, metric="success" if episodes else "offline_mse")
        written += [out / "plan_vs_epochs.png", out / "plan_vs_data.png"]
    cache.clear()  # the report holds every cell now
    print(md)
    print(f"wrote {', '.join(map(str, written))}")
    return results


def protocol_facts(cfg: PlanConfig, env: str, episodes) -> dict:
    facts = {"name": cfg.protocol, "max_steps": cfg.max_steps, "instances": len(episodes)}
    if env == "ogbench_cube" and cfg.protocol == "replay":
        trivial = sum(bool(ep.meta.get("solved_at_start")) for ep in episodes)
        facts.update(goal_offset=cfg.goal_offset, min_cube_move=cfg.min_cube_move, solved_at_start=trivial,
                     solved_at_start_fraction=trivial / max(len(episodes), 1),
                     success="every cube within 0.04 m of the goal frame's cube position (OGBench's criterion)")
    return facts


def oracle_results(make_policy, episodes, max_steps: int, seeds: list[int], cache: CellCache | None = None,
                   name: str = "oracle") -> dict:
    """Success and ms per env step of an oracle, per seed, with every run's outcome (which instances it missed)."""
    cell: dict = {"success": [], "ms_per_step": [], "runs": []}
    for s in seeds:
        rate, ms, runs = _cell(cache, f"{name}/seed{s}", lambda s=s: timed_success_rate(
            make_policy(s), tqdm(episodes, desc="oracle goal episodes", unit="episode"), max_steps))
        cell["success"].append(rate)
        cell["ms_per_step"].append(ms)
        cell["runs"].append(runs)
    cell["mean"], cell["std"] = _mean_std(cell["success"])
    return cell


def gcidm_results(cfg: PlanConfig, encoders, latents, actions, episode, train_ids, test_ids, episodes, mean, std,
                  epochs, fractions, seeds, make_policy=None, cache: CellCache | None = None,
                  name: str = "gcidm") -> dict:
    """Per encoder, data fraction and epoch count: success, planning ms per env step and offline MSE per seed.
    `make_policy(encoder, planner)`: the closed-loop policy (default: the planner on the encoder's latents)."""
    if make_policy is None:
        def make_policy(enc, planner):
            return GCIDMPolicy(enc, planner, mean, std, cfg.chunk, cfg.device)
    results: dict = {}
    runs = len(encoders) * len(fractions) * len(seeds)  # planners trained, each up to max(epochs)
    bar = tqdm(total=runs * max(epochs), desc="training planners", unit="epoch")
    # The closed loop takes longer than the training here: without its own bar the training's seemed to hang.
    goals = tqdm(total=runs * len(epochs) * len(episodes), desc="GC-IDM goal episodes", unit="episode",
                 disable=not episodes)
    for enc in encoders:
        data = PlannerData(latents[enc.label], actions, episode, cfg.chunk)
        per_enc = results.setdefault(enc.label, {})
        for frac in fractions:
            cell: dict = {str(e): {"success": [], "offline_mse": [], "ms_per_step": []} for e in epochs}
            for s in seeds:
                def run(s=s) -> dict:
                    """One planner trained on this fraction with seed s: per snapshot, its offline MSE and, with an
                    env, its closed-loop success and ms per env step."""
                    used = subsample_episodes(train_ids, frac, seed=s)
                    snaps = train_gcidm(data, used, epochs, cfg.planner, seed=s, device=cfg.device, progress=bar)
                    measured = {}
                    for e, state in snaps.items():
                        planner = make_planner(data, cfg.planner, state, cfg.device)
                        m = {"offline_mse": offline_action_mse(planner, data, test_ids, cfg.split_seed,
                                                               cfg.planner.max_goal_offset, cfg.device)}
                        if episodes:
                            m["success"], m["ms_per_step"], _ = timed_success_rate(
                                make_policy(enc, planner), _counted(episodes, goals), cfg.max_steps, cfg.execute)
                        measured[str(e)] = m
                    return measured

                measured = _cell(cache, f"{name}/{enc.label}/{frac}/seed{s}", run,
                                 ((bar, max(epochs)), (goals, len(epochs) * len(episodes))))
                for e, m in measured.items():
                    for key, value in m.items():
                        cell[e][key].append(value)
            for e in cell.values():
                e["success_mean"], e["success_std"] = _mean_std(e["success"]) if e["success"] else (None, None)
                e["ms_per_step_mean"], e["ms_per_step_std"] = (_mean_std(e["ms_per_step"]) if e["ms_per_step"]
                                                               else (None, None))
                e["offline_mse_mean"], e["offline_mse_std"] = _mean_std(e["offline_mse"])
            per_enc[str(frac)] = cell
    bar.close()
    goals.close()
    return results


def render_markdown(results, env, epochs, fractions, seeds, n_goals, cfg, planners=("gcidm",),
                    protocol: dict | None = None) -> str:
    only_gcidm = list(planners) == ["gcidm"]  # the report as it was before CEM, unchanged
    prefix = "" if only_gcidm else "GC-IDM "
    parts = [f"# {'GC-IDM planning' if only_gcidm else 'Planning'} on frozen latents\n\n"
             f"Dataset `{cfg.dataset.repo_id}`, env `{env}`, "
             f"{n_goals} goal instances, planner seeds {seeds}, chunk {cfg.chunk}, max {cfg.max_steps} env steps."
             + protocol_line(env, cfg, protocol or {})]
    rnd = results["random_policy"]
    for metric, title, scale in (("success", "Success rate (%)", 100.0), ("offline_mse", "Held-out action MSE "
                                 "(normalized units, hindsight goals)", 1.0)):
        if "gcidm" not in planners or metric == "success" and not n_goals:
            continue
        for frac in fractions:
            rows = []
            for label, per in results["encoders"].items():
                cells = per[str(frac)]
                rows.append([label] + [f"{scale * cells[str(e)][metric + '_mean']:.1f}±{scale * cells[str(e)][metric + '_std']:.1f}"
                                       if metric == "success" else
                                       f"{cells[str(e)][metric + '_mean']:.3f}±{cells[str(e)][metric + '_std']:.3f}"
                                       for e in epochs])
            if "gcidm_state" in results:  # the same planner on the simulator state: its ceiling
                cells = results["gcidm_state"][str(frac)]
                rows.append(["true state (ceiling)"] + [
                    _pm(cells[str(e)][metric + "_mean"], cells[str(e)][metric + "_std"], scale, 1)
                    if metric == "success" else _pm(cells[str(e)][metric + "_mean"], cells[str(e)][metric + "_std"],
                                                    digits=3) for e in epochs])
            if metric == "success" and rnd:
                rows.append(["random policy"] + [f"{100 * rnd['mean']:.1f}±{100 * rnd['std']:.1f}"] * len(epochs))
            parts.append(f"**{prefix}{title}, {100 * frac:g}% of the training episodes** (mean ± std over seeds)\n\n"
                         + markdown_table(["Epochs", *map(str, epochs)], rows))
    if "cem" in planners:
        parts.append(planners_side_by_side(results, epochs, fractions, seeds, cfg, planners))
    if any(p in SIM_PLANNERS for p in planners):
        parts.append(oracles_table(results, epochs, fractions, seeds, cfg))
    return "\n\n".join(parts) + "\n"


def protocol_line(env: str, cfg, facts: dict) -> str:
    if env != "ogbench_cube":
        return ""
    if cfg.protocol == "full_task":
        return (" Protocol `full_task`: a whole OGBench task (ids 1-5) from a random arm pose, goal = the task's goal "
                "rendering, success = OGBench's criterion.")
    trivial = (f" {facts['solved_at_start']} of the {facts['instances']} instances are solved at the start (the cube "
               "moves less than 0.04 m from start to goal)." if "solved_at_start" in facts else "")
    return (f" Protocol `replay` (LeWM's): start = the recorded state of a held-out demonstration's frame t, goal = "
            f"its frame t + {cfg.goal_offset}, success = every cube within 0.04 m of the goal frame's cube position."
            + trivial)


def oracles_table(results, epochs, fractions, seeds, cfg) -> str:
    """The oracles beside the floor, on the same instances: what the harness allows and what the true state gives."""
    rows = []
    if "expert" in results:
        r = results["expert"]
        rows.append(["scripted expert", _pm(r["mean"], r["std"], 100.0), _pm(*_mean_std(r["ms_per_step"]), digits=2),
                     "OGBench's CubeMarkovOracle given the goal cube pose (privileged state)"])
    if "demo" in results:
        r = results["demo"]
        rows.append(["demonstration's actions", _pm(r["mean"], r["std"], 100.0),
                     _pm(*_mean_std(r["ms_per_step"]), digits=2), "the recorded actions from start to goal, open loop"])
    if "gcidm_state" in results:  # the planner's ceiling at every planner budget the latent planners get
        frac = str(max(fractions))
        for e in map(str, epochs):
            g = results["gcidm_state"][frac][e]
            rows.append([f"GC-IDM on true state, {e} epochs", _pm(g["success_mean"], g["success_std"], 100.0),
                         _pm(g["ms_per_step_mean"], g["ms_per_step_std"], digits=2),
                         f"sim.qpos + sim.qvel in place of a latent; {100 * float(frac):g}% of the training "
                         "episodes"])
    rnd = results["random_policy"]
    if rnd:
        rows.append(["random policy", _pm(rnd["mean"], rnd["std"], 100.0), _pm(*_mean_std(rnd["ms_per_step"]),
                                                                                digits=2), "the floor"])
    return (f"**Oracles and floor on the same instances** (success rate %, mean ± std over seeds {seeds}; wall time "
            "per env step in ms)\n\n" + markdown_table(["Policy", "Success (%)", "ms / env step", "What"], rows))


def _pm(mean, std, scale: float = 1.0, digits: int = 1) -> str:
    return "n/a" if mean is None else f"{scale * mean:.{digits}f}±{scale * std:.{digits}f}"


def planners_side_by_side(results, epochs, fractions, seeds, cfg, planners) -> str:
    """One row per encoder and planner: GC-IDM at its largest epoch count and data fraction (its sweep is in the
    tables above), CEM once (it is not trained, so epochs and fractions do not apply), the random floor last."""
    c = cfg.cem
    e, frac = str(max(epochs)), str(max(fractions))
    rows = []
    for label, cem in results["cem"].items():
        if "gcidm" in planners:
            g = results["encoders"][label][frac][e]
            rows.append([label, "GC-IDM", _pm(g["success_mean"], g["success_std"], 100.0),
                         _pm(g["ms_per_step_mean"], g["ms_per_step_std"], digits=2),
                         f"{e} epochs on {100 * float(frac):g}% of the training episodes"])
        if "skipped" in cem:
            rows.append([label, "CEM", "n/a", "n/a", cem["skipped"]])
        else:
            rows.append([label, "CEM", _pm(cem["success_mean"], cem["success_std"], 100.0),
                         _pm(cem["ms_per_step_mean"], cem["ms_per_step_std"], digits=2),
                         f"none; {cem['history']} context frame(s), frameskip {cem['frameskip']}"])
    rnd = results["random_policy"]
    if rnd:
        rows.append(["random policy", "-", _pm(rnd["mean"], rnd["std"], 100.0),
                     _pm(*_mean_std(rnd["ms_per_step"]), digits=2), "none"])
    return (f"**Planners side by side** (success rate %, planning wall time per env step in ms on `{cfg.device}`, "
            f"mean ± std over seeds {seeds}). CEM: {c.samples} samples, {c.elites} elites, {c.iterations} "
            f"iterations, horizon {c.horizon} model steps, {c.receding_horizon} chunk(s) executed per plan, cost = "
            "squared distance of the last predicted latent to the goal latent.\n\n"
            + markdown_table(["Encoder", "Planner", "Success (%)", "ms / env step", "Planner training"], rows))


def write_plots(results, epochs, fractions, out: Path, metric: str) -> None:
    ylabel = "success rate" if metric == "success" else "held-out action MSE"
    rnd = results.get("random_policy") or {}
    floor = ("random policy", rnd["mean"]) if metric == "success" and rnd else None
    full = max(fractions)
    series = {lab: (epochs, [per[str(full)][str(e)][f"{metric}_mean"] for e in epochs],
                    [per[str(full)][str(e)][f"{metric}_std"] for e in epochs])
              for lab, per in results["encoders"].items()}
    line_plot(series, "planner epochs", ylabel, out / "plan_vs_epochs.png", f"{100 * full:g}% of the demonstrations",
              floor=floor)
    fr = sorted(fractions)
    last = str(max(epochs))
    series = {lab: (fr, [per[str(f)][last][f"{metric}_mean"] for f in fr], [per[str(f)][last][f"{metric}_std"] for f in fr])
              for lab, per in results["encoders"].items()}
    line_plot(series, "fraction of demonstrations", ylabel, out / "plan_vs_data.png", f"{last} planner epochs",
              floor=floor)


def main() -> None:
    run_main(plan, PlanConfig)


if __name__ == "__main__":
    main()
