"""`lerobot-psg-plan`: GC-IDM goal-conditioned planning on frozen latents (paper Table 3 and its figure).

    lerobot-psg-plan --encoders=psg=<ckpt>,lewm=<ckpt> --dataset.repo_id=<repo> --dataset.root=<folder> \
        --env=ogbench_cube --epochs=5,10,25,100 --data_fractions=0.05,0.25,0.5,1.0 --seeds=0,1,2 \
        --num_eval_episodes=200 --output_dir=outputs/plan

For every encoder x data fraction x seed one planner is trained (constant LR, snapshots at each epoch count) and
each snapshot is run closed loop on the same goal instances; a random policy on the same instances is the floor.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_psg.evaluation.action_chunks import normalize
from lerobot_psg.evaluation.closed_loop import GCIDMPolicy, RandomPolicy, success_rate
from lerobot_psg.evaluation.common_cli import parse_floats, parse_ints, run_main, setup, split_list
from lerobot_psg.evaluation.dataset import DatasetArgs, iterate_images, load_frame_table
from lerobot_psg.evaluation.encoders import build_encoders, embed_all
from lerobot_psg.evaluation.gcidm import PlannerData, PlannerTraining, make_planner, offline_action_mse, train_gcidm
from lerobot_psg.evaluation.goal_envs import (ENV_CHOICES, aloha_episodes, detect_env, ogbench_episodes,
                                              planar_arm_episodes)
from lerobot_psg.evaluation.report import line_plot, markdown_table, write_json
from lerobot_psg.evaluation.held_out import held_out_split, resolve_camera
from lerobot_psg.evaluation.split import subsample_episodes

logger = logging.getLogger(__name__)


@dataclass
class PlanConfig:
    encoders: str = ""  # comma-separated encoder specs (see lerobot_psg.evaluation.encoders)
    dataset: DatasetArgs = field(default_factory=DatasetArgs)
    output_dir: str = "outputs/plan"
    env: str = "auto"  # planar_arm | aloha_transfer_cube | aloha_insertion | ogbench_cube | none (offline only)
    epochs: str = "5,10,25,100"
    data_fractions: str = "1.0,0.25"  # fractions of the training episodes
    seeds: str = "0,1,2"  # planner seeds (mean +- std over them)
    chunk: int = 5  # actions predicted per planner call
    execute: int | None = None  # actions run before re-planning; None: the whole chunk
    planner: PlannerTraining = field(default_factory=PlannerTraining)
    num_eval_episodes: int = 50
    max_steps: int = 200  # env steps per goal-reaching episode
    eval_seed_start: int = 1000  # sim envs: eval seeds, disjoint from the demo seeds (0..999)
    goal_offset: int | None = None  # planar_arm: goal frames after the start (None: the episode's last frame)
    tolerance: float = 0.1  # planar_arm: success when every joint is within this many rad of the goal
    min_goal_distance: float = 0.5  # planar_arm: only start/goal pairs at least this far apart (rad)
    test_fraction: float = 0.2  # held-out episodes (offline MSE; planar_arm start/goal pairs)
    split_seed: int = 0
    # Test on episodes an encoder was pretrained on anyway (refused by default; written into the report).
    allow_trained_episodes: bool = False
    batch_size: int = 64
    device: str = "cpu"
    timm_image_size: int = 224


def goal_episodes(cfg: PlanConfig, env: str, table, test_ids) -> list:
    hw = table.features[table.camera_key]["shape"][:2]
    if env == "planar_arm":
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


def plan(cfg: PlanConfig) -> dict:
    setup(cfg.split_seed)
    epochs, fractions, seeds = parse_ints(cfg.epochs), parse_floats(cfg.data_fractions), parse_ints(cfg.seeds)
    if not epochs or min(epochs) < 1 or not seeds or not fractions:
        raise ValueError("--epochs, --data_fractions and --seeds need at least one value each (epochs >= 1)")
    table = load_frame_table(cfg.dataset)
    env = detect_env(cfg.dataset.repo_id, str(table.root), table.features) if cfg.env == "auto" else cfg.env
    if env not in ENV_CHOICES:
        raise ValueError(f"unknown env {env!r}; choose one of {ENV_CHOICES}")
    encoders = build_encoders(split_list(cfg.encoders), device=cfg.device, timm_image_size=cfg.timm_image_size,
                              seed=cfg.split_seed)
    table = resolve_camera(table, encoders, cfg.dataset.camera_key)
    split = held_out_split(encoders, table, cfg.dataset.repo_id, cfg.test_fraction, cfg.split_seed,
                           cfg.allow_trained_episodes)
    train_ids, test_ids = split.train, split.test
    logger.info("camera %s, %d train / %d test episodes (%s)", table.camera_key, len(train_ids), len(test_ids),
                split.leak_check)
    mean, std = table.action_mean_std("action")
    raw_actions = table.column("action")
    actions = normalize(raw_actions, mean, std)
    latents = embed_all(encoders, iterate_images(table, cfg.dataset.repo_id, batch_size=cfg.batch_size), len(table),
                        cfg.device)
    episodes = goal_episodes(cfg, env, table, test_ids) if env != "none" else []

    results: dict = {"random_policy": {}, "encoders": {}}
    if episodes:
        rates = []
        for s in seeds:
            rp = RandomPolicy(mean, std, raw_actions.min(0), raw_actions.max(0), cfg.chunk, seed=s)
            rates.append(success_rate(rp, episodes, cfg.max_steps, cfg.execute)[0])
        results["random_policy"] = {"success": rates, "mean": float(np.mean(rates)), "std": float(np.std(rates))}
    bar = tqdm(total=len(encoders) * len(fractions) * len(seeds) * max(epochs), desc="training planners",
               unit="epoch")
    for enc in encoders:
        data = PlannerData(latents[enc.label], actions, table.episode, cfg.chunk)
        per_enc = results["encoders"].setdefault(enc.label, {})
        for frac in fractions:
            cell: dict = {str(e): {"success": [], "offline_mse": []} for e in epochs}
            for s in seeds:
                used = subsample_episodes(train_ids, frac, seed=s)
                snaps = train_gcidm(data, used, epochs, cfg.planner, seed=s, device=cfg.device, progress=bar)
                for e, state in snaps.items():
                    planner = make_planner(data, cfg.planner, state, cfg.device)
                    cell[str(e)]["offline_mse"].append(
                        offline_action_mse(planner, data, test_ids, cfg.split_seed, cfg.planner.max_goal_offset,
                                           cfg.device))
                    if episodes:
                        policy = GCIDMPolicy(enc, planner, mean, std, cfg.chunk, cfg.device)
                        cell[str(e)]["success"].append(success_rate(policy, episodes, cfg.max_steps, cfg.execute)[0])
            for e in cell.values():
                e["success_mean"], e["success_std"] = _mean_std(e["success"]) if e["success"] else (None, None)
                e["offline_mse_mean"], e["offline_mse_std"] = _mean_std(e["offline_mse"])
            per_enc[str(frac)] = cell
    bar.close()

    out = Path(cfg.output_dir)
    write_json(out / "plan.json", {
        "config": {**vars(cfg), "dataset": vars(cfg.dataset), "planner": vars(cfg.planner)}, "env": env,
        "encoders": {e.label: e.spec for e in encoders},
        "split": {"train_episodes": train_ids.tolist(), "test_episodes": test_ids.tolist(),
                  "leak_check": split.leak_check}, "camera": table.camera_key,
        "goal_instances": [ep.name for ep in episodes], "results": results})
    md = render_markdown(results, env, epochs, fractions, seeds, len(episodes), cfg)
    (out / "plan.md").write_text(md)
    write_plots(results, epochs, fractions, out, metric="success" if episodes else "offline_mse")
    print(md)
    print(f"wrote {out / 'plan.json'}, {out / 'plan.md'}, {out / 'plan_vs_epochs.png'}, {out / 'plan_vs_data.png'}")
    return results


def render_markdown(results, env, epochs, fractions, seeds, n_goals, cfg) -> str:
    parts = [f"# GC-IDM planning on frozen latents\n\nDataset `{cfg.dataset.repo_id}`, env `{env}`, "
             f"{n_goals} goal instances, planner seeds {seeds}, chunk {cfg.chunk}, max {cfg.max_steps} env steps."]
    rnd = results["random_policy"]
    for metric, title, scale in (("success", "Success rate (%)", 100.0), ("offline_mse", "Held-out action MSE "
                                 "(normalized units, hindsight goals)", 1.0)):
        if metric == "success" and not n_goals:
            continue
        for frac in fractions:
            rows = []
            for label, per in results["encoders"].items():
                cells = per[str(frac)]
                rows.append([label] + [f"{scale * cells[str(e)][metric + '_mean']:.1f}±{scale * cells[str(e)][metric + '_std']:.1f}"
                                       if metric == "success" else
                                       f"{cells[str(e)][metric + '_mean']:.3f}±{cells[str(e)][metric + '_std']:.3f}"
                                       for e in epochs])
            if metric == "success" and rnd:
                rows.append(["random policy"] + [f"{100 * rnd['mean']:.1f}±{100 * rnd['std']:.1f}"] * len(epochs))
            parts.append(f"**{title}, {100 * frac:g}% of the training episodes** (mean ± std over seeds)\n\n"
                         + markdown_table(["Epochs", *map(str, epochs)], rows))
    return "\n\n".join(parts) + "\n"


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
