"""Which `chunk_size` works best for psg_jepa on ALOHA transfer cube: one script, every chunk size side by side.

For each chunk size (and seed) the script trains a psg_jepa policy on the same frozen encoder and the same
demonstrations, writes it as a LeRobot policy checkpoint, and evaluates it with the real `lerobot-eval` on
`aloha_fast` with the same episode seeds. Reported per chunk size: success rate, mean max reward (transfer cube's
reward stages: 1 touched, 2 lifted, 3 transferred, 4 success; a useful signal when every success rate is low) and
the training L1.

Only the head (and the proprio projector) is trained, as in the CPU example (`--policy.freeze_encoder=true`).
With the encoder frozen its latents are fixed, so they are computed once for every frame and the head is trained on
them (`lerobot_psg.policy.frozen_cache`: the same windows, padding, loss and presets as `lerobot-train
--policy.type=psg_jepa`, at a fraction of the cost). The policies it writes are ordinary checkpoints.

    lerobot-psg-record --env=aloha_transfer_cube --num_episodes=50 --root=data/aloha_transfer_cube_96 \\
        --image_size=96 --cameras=top
    lerobot-train --policy.type=psg_world_model ... --output_dir=outputs/wm_psg    # docs/results.md, section 5
    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/chunk_size_sweep.py \\
        --dataset_root=data/aloha_transfer_cube_96 --encoder=outputs/wm_psg --output_dir=outputs/chunk_sweep

Writes results.json, results.md and chunk_size_sweep.png to --output_dir. Every finished run is kept in
runs.json there, so rerunning with more --seeds (or after an interruption) only runs what is missing.

Measured 2026-12-14 on the 2-core CPU (docs/results.md, section 6): 50 demos at 96x96, the 600-step psg encoder,
`--seeds=0,1 --eval_episodes=10 --eval_batch=2`, about 5 min per run. No chunk size succeeded (0/20 each); mean max
reward 0.10 (chunk 1), 0.45 (8), 0.50 (16), 0.50 (25), 0.40 (50), each ± 0.17-0.18 sem: one-step chunks are clearly
worse, 8 to 50 are within noise of each other. The ALOHA configs use 16, the best with ties going to the smaller.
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


def build_policy(args, meta, chunk_size: int):
    from lerobot.policies.factory import make_policy

    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig

    cfg = PSGJEPAConfig(encoder_path=args.encoder, freeze_encoder=True, chunk_size=chunk_size,
                        n_action_steps=chunk_size, device=args.device)
    return make_policy(cfg, ds_meta=meta)  # what lerobot-train calls: features from the dataset, encoder loaded


def evaluate(checkpoint: Path, args, out: Path, env_seed: int) -> dict:
    return lerobot_eval_aloha_fast(checkpoint, out, args.image_hw, args.eval_episodes, env_seed,
                                   batch_size=args.eval_batch, device=args.device)


def summarize(results: list[dict]) -> dict:
    by_chunk: dict[int, list[dict]] = {}
    for r in results:
        by_chunk.setdefault(r["chunk_size"], []).append(r)
    table = {}
    for chunk, runs in sorted(by_chunk.items()):
        rewards = np.concatenate([r["max_rewards"] for r in runs])
        table[chunk] = {
            "seeds": len(runs),
            "episodes": len(rewards),
            "success_rate": float(np.mean([r["success_rate"] for r in runs])),
            "avg_max_reward": float(rewards.mean()),
            "avg_max_reward_sem": float(rewards.std(ddof=1) / np.sqrt(len(rewards))) if len(rewards) > 1 else 0.0,
            "lifted_rate": float(np.mean(rewards >= 2)),
            "train_l1": float(np.mean([r["train_l1"] for r in runs])),
        }
    return table


def write_report(table: dict, args, out: Path) -> None:
    from lerobot_psg.evaluation.report import line_plot, markdown_table, write_json

    rows = [[str(c), str(v["seeds"]), str(v["episodes"]), f"{100 * v['success_rate']:.0f}%",
             f"{v['avg_max_reward']:.2f} ± {v['avg_max_reward_sem']:.2f}", f"{100 * v['lifted_rate']:.0f}%",
             f"{v['train_l1']:.3f}"] for c, v in table.items()]
    header = ["chunk_size (= n_action_steps)", "seeds", "eval episodes", "success", "mean max reward (0-4) ± sem",
              "lifted (reward >= 2)", "train L1 (normalized)"]
    # Ties go to the smaller chunk (it re-plans more often for the same cost per query).
    best = max(table, key=lambda c: (table[c]["success_rate"], table[c]["avg_max_reward"], -c))
    text = (f"Encoder {args.encoder} (frozen), dataset {args.dataset_root}, {args.steps} head steps at batch "
            f"{args.batch_size}, lerobot-eval on aloha_fast {args.image_hw[0]}x{args.image_hw[1]}, env seeds "
            f"{args.eval_seed} + 100 x training seed onwards.\n\n"
            + markdown_table(header, rows)
            + f"\n\nBest by success rate, then mean max reward (ties: the smaller chunk): chunk_size={best}.\n")
    (out / "results.md").write_text(text)
    write_json(out / "results.json", {"args": {k: str(v) for k, v in vars(args).items()}, "by_chunk_size": table,
                                      "best_chunk_size": best})
    chunks = list(table)
    line_plot({"mean max reward (0-4)": (chunks, [table[c]["avg_max_reward"] for c in chunks],
                                         [table[c]["avg_max_reward_sem"] for c in chunks]),
               "success rate x 4": (chunks, [4 * table[c]["success_rate"] for c in chunks], None)},
              xlabel="chunk_size (= n_action_steps)", ylabel="reward stage reached", path=out / "chunk_size_sweep.png",
              title="psg_jepa on ALOHA transfer cube (aloha_fast)")
    print(text)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset_root", required=True, help="a LeRobotDataset recorded with lerobot-psg-record")
    p.add_argument("--repo_id", default="local/aloha_transfer_cube")
    p.add_argument("--encoder", required=True, help="psg_world_model checkpoint (folder or Hub repo id)")
    p.add_argument("--chunk_sizes", default="1,8,16,25,50")
    p.add_argument("--seeds", default="0")
    p.add_argument("--steps", type=int, default=2000, help="head training steps per run")
    p.add_argument("--batch_size", type=int, default=64)
    p.add_argument("--eval_episodes", type=int, default=10)
    p.add_argument("--eval_batch", type=int, default=1, help="lerobot-eval --eval.batch_size (envs in parallel)")
    p.add_argument("--eval_seed", type=int, default=1000,
                   help="first env seed of training seed 0 (seed s starts at eval_seed + 100 s); demos use 0..999")
    p.add_argument("--device", default="cpu")
    p.add_argument("--output_dir", type=Path, default=Path("outputs/chunk_size_sweep"))
    args = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_psg.evaluation.common_cli import parse_ints, setup
    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table

    setup(seed=0, threads=int(os.environ.get("OMP_NUM_THREADS", "1")))
    out = args.output_dir.resolve()
    out.mkdir(parents=True, exist_ok=True)
    meta = LeRobotDatasetMetadata(args.repo_id, root=args.dataset_root)
    table = load_frame_table(DatasetArgs(repo_id=args.repo_id, root=args.dataset_root))
    args.image_hw = tuple(meta.features[table.camera_key]["shape"][:2])
    chunk_sizes, seeds = parse_ints(args.chunk_sizes), parse_ints(args.seeds)

    from lerobot_psg.policy.frozen_cache import cache_inputs, train_head

    cache_file = out / "inputs_cache.pt"  # reused by a rerun with the same encoder and dataset
    key = {"encoder": str(Path(args.encoder).resolve()), "dataset": str(Path(args.dataset_root).resolve())}
    cached = torch.load(cache_file, weights_only=False) if cache_file.is_file() else None  # our own file
    if cached is not None and cached["key"] == key:
        cache = cached["tensors"]
    else:
        policy = build_policy(args, meta, chunk_sizes[0])
        preprocessor, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
        cache = cache_inputs(policy, preprocessor, table, args.repo_id)
        torch.save({"key": key, "tensors": cache}, cache_file)

    # Runs already in runs.json (an interrupted sweep, or more seeds added later) are kept, not redone.
    runs_file = out / "runs.json"
    results = json.loads(runs_file.read_text()) if runs_file.is_file() else []
    for chunk in chunk_sizes:
        for seed in seeds:
            if any(r["chunk_size"] == chunk and r["seed"] == seed for r in results):
                continue
            torch.manual_seed(seed)
            policy = build_policy(args, meta, chunk)
            t_train = time.time()
            train_l1 = train_head(policy, cache, args.steps, args.batch_size, seed)
            t_eval = time.time()
            ckpt = out / f"chunk{chunk}_seed{seed}" / "pretrained_model"
            preprocessor, postprocessor = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
            for part in (policy, preprocessor, postprocessor):
                part.save_pretrained(ckpt)
            run = {"chunk_size": chunk, "seed": seed, "train_l1": train_l1,
                   # Every chunk size meets the same episodes; each training seed meets new ones.
                   **evaluate(ckpt, args, out / f"chunk{chunk}_seed{seed}" / "eval", args.eval_seed + 100 * seed),
                   "train_seconds": round(t_eval - t_train, 1), "eval_seconds": round(time.time() - t_eval, 1)}
            results.append(run)
            print(json.dumps({k: v for k, v in run.items() if k != "max_rewards"}), flush=True)
            runs_file.write_text(json.dumps(results, indent=2))
    selected = [r for r in results if r["chunk_size"] in chunk_sizes and r["seed"] in seeds]
    write_report(summarize(selected), args, out)


if __name__ == "__main__":
    main()
