"""What psg_jepa needs to solve ALOHA transfer cube: the levers of issue 9, side by side on one set of demos.

Each named run trains a psg_jepa policy on the same demonstrations with a frozen encoder (the head is trained on
inputs encoded once, `lerobot_psg.policy.frozen_cache`), writes it as an ordinary LeRobot checkpoint and evaluates
it with the real `lerobot-eval` on `aloha_fast`, every run on the same env seeds. Runs:

    state_ceiling   no camera: joints + the true cube pose (observation.environment_state). The ceiling of
                    everything after the encoder (chunking, normalization, the gripper, the eval loop).
    joints_only     no camera, joints only: the floor (the policy cannot know where the cube is).
    cls             the encoder's latent z (projected CLS) of each frame, the policy's default readout.
    patches         z plus a spatial attention readout of the ViT's patch tokens (--policy.visual_readout=patches).
    <run>@<enc>     any image run on another encoder of --encoders, e.g. patches@random, cls@lewm; `random` is a
                    random-init encoder of --random_size, the floor of pretraining.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/policy_levers.py --dataset_root=data/tc200 \\
        --encoders=psg=outputs/wm_psg --runs=state_ceiling,joints_only,cls,patches,patches@random \\
        --episodes=50 --output_dir=outputs/levers

Every finished run is kept in runs.json (keyed by run, demos, cameras and seed); a rerun only does what is
missing. results.md / results.json / policy_levers.png summarize the selected runs.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from aloha_eval import lerobot_eval_aloha_fast

IMAGE_RUNS = {"cls": {"visual_readout": "cls"}, "patches": {"visual_readout": "patches"}}
STATE_RUNS = {"state_ceiling": {"camera_keys": [], "use_env_state": True},
              "joints_only": {"camera_keys": [], "use_env_state": False}}


def parse_run(name: str, encoders: dict[str, str]) -> dict:
    base, _, encoder = name.partition("@")
    if base in STATE_RUNS:
        return {"name": name, "encoder": None, "policy": STATE_RUNS[base],
                "eval_extra": ["--env.include_env_state=true"] if STATE_RUNS[base]["use_env_state"] else []}
    if base not in IMAGE_RUNS:
        raise SystemExit(f"unknown run {name!r}: use one of {sorted(STATE_RUNS) + sorted(IMAGE_RUNS)}, optionally "
                         f"@<encoder> for the image runs")
    encoder = encoder or "psg"
    if encoder != "random" and encoder not in encoders:
        raise SystemExit(f"run {name!r} needs encoder {encoder!r}: pass --encoders={encoder}=<checkpoint>")
    return {"name": name, "encoder": encoder, "policy": IMAGE_RUNS[base], "eval_extra": []}


def build_policy(run: dict, args, meta, encoders: dict[str, str], seed: int):
    from lerobot.policies.factory import make_policy

    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig

    policy_args = dict(run["policy"])
    policy_args.setdefault("camera_keys", [f"observation.images.{c}" for c in args.cameras.split(",")])
    encoder = run["encoder"]
    torch.manual_seed(seed)  # the random-init encoder, the readout and the head
    cfg = PSGJEPAConfig(encoder_path=encoders.get(encoder), model_size=args.random_size, freeze_encoder=True,
                        chunk_size=args.chunk_size, n_action_steps=args.n_action_steps or args.chunk_size,
                        temporal_ensemble_coeff=args.temporal_ensemble_coeff, device=args.device, **policy_args)
    return make_policy(cfg, ds_meta=meta)


def get_cache(run: dict, policy, preprocessor, table, args, out: Path, seed: int):
    """The frozen encoder's outputs are cached on disk per encoder, kind and demos; state columns are cheap."""
    from lerobot_psg.policy.frozen_cache import CachedInputs, encode_frames, normalized_columns

    cfg = policy.config
    visual = None
    if cfg.cameras:
        kind = "tokens" if cfg.visual_readout == "patches" else "latents"
        enc = run["encoder"] if run["encoder"] != "random" else f"random{seed}"
        cams = "+".join(c.split(".")[-1] for c in cfg.cameras)
        path = out / "cache" / f"{enc}_{kind}_{cams}_ep{args.episodes}.pt"
        if path.is_file():
            visual = torch.load(path)
        else:
            visual = encode_frames(policy, table, args.repo_id, visual_dtype=torch.float16)
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.save(visual, path)
    return CachedInputs(visual=visual, **normalized_columns(policy, preprocessor, table))


def summarize(results: list[dict]) -> dict:
    by_run: dict[str, list[dict]] = {}
    for r in results:
        by_run.setdefault(r["label"], []).append(r)
    table = {}
    for label, runs in by_run.items():
        rewards = np.concatenate([r["max_rewards"] for r in runs])
        rates = [r["success_rate"] for r in runs]
        table[label] = {
            "seeds": len(runs), "episodes": len(rewards),
            "success_rate": float(np.mean(rates)), "success_std": float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0,
            "avg_max_reward": float(rewards.mean()),
            "lifted_rate": float(np.mean(rewards >= 2)),
            "train_l1": float(np.mean([r["train_l1"] for r in runs])),
            "train_seconds": float(np.mean([r["train_seconds"] for r in runs])),
            "trainable_params": runs[0]["trainable_params"],
        }
    return table


def write_report(table: dict, args, out: Path) -> None:
    from lerobot_psg.evaluation.report import markdown_table, write_json, _plt

    header = ["run", "demos", "seeds", "eval episodes", "success (mean ± std over seeds)", "mean max reward (0-4)",
              "lifted (reward >= 2)", "train L1", "head train s", "trainable params"]
    rows = [[label, str(args.episodes), str(v["seeds"]), str(v["episodes"]),
             f"{100 * v['success_rate']:.0f}% ± {100 * v['success_std']:.0f}", f"{v['avg_max_reward']:.2f}",
             f"{100 * v['lifted_rate']:.0f}%", f"{v['train_l1']:.3f}", f"{v['train_seconds']:.0f}",
             f"{v['trainable_params'] / 1e6:.2f} M"] for label, v in table.items()]
    text = (f"Dataset {args.dataset_root} (first {args.episodes} demos), cameras {args.cameras}, chunk "
            f"{args.chunk_size}, {args.n_action_steps or args.chunk_size} actions per query, temporal ensembling "
            f"{args.temporal_ensemble_coeff}, {args.steps} head steps at batch {args.batch_size} on cached frozen-encoder inputs, "
            f"lerobot-eval on aloha_fast, {args.eval_episodes} episodes per seed from env seed {args.eval_seed} "
            f"+ 100 x seed. Encoders: {args.encoders or '-'}; random = random init ({args.random_size}).\n\n"
            + markdown_table(header, rows) + "\n")
    (out / "results.md").write_text(text)
    write_json(out / "results.json", {"args": {k: str(v) for k, v in vars(args).items()}, "runs": table})
    plt = _plt()
    fig, ax = plt.subplots(figsize=(1.2 * len(table) + 2, 3.4))
    labels = list(table)
    ax.bar(labels, [100 * table[k]["success_rate"] for k in labels],
           yerr=[100 * table[k]["success_std"] for k in labels], color="tab:blue", label="success %")
    ax.plot(labels, [25 * table[k]["avg_max_reward"] for k in labels], "o", color="tab:orange",
            label="mean max reward x 25")
    ax.set_ylim(0, 100)
    ax.set_ylabel("%")
    ax.set_title(f"psg_jepa levers, ALOHA transfer cube ({args.episodes} demos)")
    ax.legend(loc="upper right", fontsize=8)
    plt.setp(ax.get_xticklabels(), rotation=20, ha="right")
    fig.tight_layout()
    fig.savefig(out / "policy_levers.png", dpi=120)
    plt.close(fig)
    print(text)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset_root", required=True)
    p.add_argument("--repo_id", default="local/aloha_transfer_cube")
    p.add_argument("--encoders", default="", help="name=checkpoint,... (psg_world_model checkpoints)")
    p.add_argument("--runs", default="state_ceiling,joints_only,cls,patches")
    p.add_argument("--episodes", type=int, default=50, help="train on the first N demos of the dataset")
    p.add_argument("--cameras", default="top", help="comma-separated cameras of the image runs")
    p.add_argument("--chunk_size", type=int, default=16)
    p.add_argument("--n_action_steps", type=int, default=None, help="actions executed per query (default: chunk)")
    p.add_argument("--temporal_ensemble_coeff", type=float, default=None, help="ACT temporal ensembling (needs "
                   "--n_action_steps=1)")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch_size", type=int, default=64)
    p.add_argument("--seeds", default="0")
    p.add_argument("--eval_episodes", type=int, default=20)
    p.add_argument("--eval_seed", type=int, default=1000)
    p.add_argument("--random_size", default="cpu", help="model_size of the random-init encoder")
    p.add_argument("--device", default="cpu")
    p.add_argument("--output_dir", type=Path, default=Path("outputs/policy_levers"))
    args = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_psg.evaluation.common_cli import parse_ints, setup, split_list
    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table
    from lerobot_psg.policy.frozen_cache import train_head

    setup(seed=0, threads=int(os.environ.get("OMP_NUM_THREADS", "1")))
    out = args.output_dir.resolve()
    out.mkdir(parents=True, exist_ok=True)
    encoders = dict(e.split("=", 1) for e in split_list(args.encoders))
    runs = [parse_run(name, encoders) for name in split_list(args.runs)]
    meta = LeRobotDatasetMetadata(args.repo_id, root=args.dataset_root)
    table = load_frame_table(DatasetArgs(repo_id=args.repo_id, root=args.dataset_root,
                                         episodes=list(range(args.episodes))))
    first_camera = f"observation.images.{args.cameras.split(',')[0]}"
    image_hw = tuple(meta.features[first_camera]["shape"][:2])

    runs_file = out / "runs.json"
    results = json.loads(runs_file.read_text()) if runs_file.is_file() else []
    selected = []
    for run in runs:
        for seed in parse_ints(args.seeds):
            key = {"run": run["name"], "episodes": args.episodes, "cameras": args.cameras, "seed": seed,
                   "steps": args.steps, "chunk_size": args.chunk_size,
                   "n_action_steps": args.n_action_steps or args.chunk_size, "te": args.temporal_ensemble_coeff}
            done = [r for r in results if r["key"] == key]
            if done:
                selected.append(done[0])
                continue
            policy = build_policy(run, args, meta, encoders, seed)
            preprocessor, postprocessor = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
            cache = get_cache(run, policy, preprocessor, table, args, out, seed)
            t0 = time.time()
            train_l1 = train_head(policy, cache, args.steps, args.batch_size, seed)
            train_seconds = time.time() - t0
            tag = (f"{run['name'].replace('@', '_at_')}_ep{args.episodes}_{args.cameras.replace(',', '+')}"
                   f"_c{args.chunk_size}x{key['n_action_steps']}{'_te' if key['te'] is not None else ''}"
                   f"_{args.steps}_s{seed}")
            ckpt = out / tag / "pretrained_model"
            for part in (policy, preprocessor, postprocessor):
                part.save_pretrained(ckpt)
            t1 = time.time()
            cams = args.cameras if policy.config.cameras else args.cameras.split(",")[0]
            res = lerobot_eval_aloha_fast(ckpt, out / tag / "eval", image_hw, args.eval_episodes,
                                          args.eval_seed + 100 * seed, cameras=cams, device=args.device,
                                          extra=run["eval_extra"])
            row = {"key": key, "label": run["name"], **res, "train_l1": train_l1,
                   "train_seconds": round(train_seconds, 1), "eval_seconds": round(time.time() - t1, 1),
                   "trainable_params": sum(p.numel() for p in policy.parameters() if p.requires_grad)}
            results.append(row)
            selected.append(row)
            runs_file.write_text(json.dumps(results, indent=2))
            print(json.dumps({k: v for k, v in row.items() if k != "max_rewards"}), flush=True)
    write_report(summarize(selected), args, out)


if __name__ == "__main__":
    main()
