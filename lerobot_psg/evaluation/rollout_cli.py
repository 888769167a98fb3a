"""`lerobot-psg-rollout`: open-loop latent rollout MSE vs horizon for several world-model checkpoints.

    lerobot-psg-rollout --encoders=psg=<ckpt>,lewm=<ckpt> --dataset.repo_id=<repo> --dataset.root=<folder> \
        --num_segments=512 --horizons=5,10,15,20,25,30 --output_dir=outputs/rollout
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lerobot_psg.evaluation.action_chunks import normalize
from lerobot_psg.evaluation.held_out import held_out_split, resolve_camera
from lerobot_psg.evaluation.common_cli import parse_ints, run_main, setup, split_list
from lerobot_psg.evaluation.dataset import DatasetArgs, iterate_images, load_frame_table
from lerobot_psg.evaluation.encoders import build_encoders, embed_all
from lerobot_psg.evaluation.report import line_plot, markdown_table, write_json
from lerobot_psg.evaluation.rollout import prepare_segments, rollout_mse

logger = logging.getLogger(__name__)


@dataclass
class RolloutConfig:
    encoders: str = ""  # comma-separated psg_world_model checkpoints (label=path allowed)
    dataset: DatasetArgs = field(default_factory=DatasetArgs)
    output_dir: str = "outputs/rollout"
    num_segments: int = 512
    horizons: str = "5,10,15,20,25,30"  # model steps reported in the table (the curve covers 1..max)
    context: int | None = None  # observed frames; None: the model's context (num_frames - 1, i.e. 3)
    # Segments come from held-out episodes: those no compared encoder was pretrained on, else a seeded split.
    test_fraction: float = 0.2
    allow_trained_episodes: bool = False  # roll out on pretraining episodes anyway (written into the report)
    seed: int = 0
    batch_size: int = 64
    device: str = "cpu"


def evaluate_checkpoint(encoder, table, cfg: RolloutConfig, max_horizon: int) -> dict:
    model = encoder.world_model
    wm = model.cfg
    context = cfg.context or wm.context_frames
    mean, std = table.action_mean_std("action")
    actions = normalize(table.column("action"), mean, std)
    if actions.shape[1] != wm.action_dim:
        raise ValueError(f"{encoder.label} was trained on {wm.action_dim}-dim actions, the dataset has "
                         f"{actions.shape[1]}: evaluate it on the dataset it was trained on")
    starts, frames, chunks = prepare_segments(table.episode, actions, context, max_horizon, wm.frameskip,
                                              cfg.num_segments, cfg.seed)
    needed = np.unique(frames)
    z = embed_all([encoder], iterate_images(table, cfg.dataset.repo_id, needed, cfg.batch_size), len(needed),
                  cfg.device)[encoder.label]
    lookup = {int(p): k for k, p in enumerate(needed)}
    latents = torch.as_tensor(z[np.vectorize(lookup.get)(frames)], dtype=torch.float32, device=cfg.device)
    chunk_t = torch.as_tensor(chunks, dtype=torch.float32, device=cfg.device)
    total = torch.zeros(max_horizon, dtype=torch.float64)
    for b in tqdm(range(0, len(starts), cfg.batch_size), desc=f"rollout {encoder.label}", unit="batch"):
        sl = slice(b, b + cfg.batch_size)
        total += rollout_mse(model, latents[sl], chunk_t[sl], context).double().cpu() * len(starts[sl])
    mse = (total / len(starts)).tolist()
    return {"frameskip": wm.frameskip, "context": context, "num_segments": int(len(starts)),
            "mse_per_horizon": mse, "latent_variance": float(latents.var(dim=(0, 1)).mean())}


def rollout(cfg: RolloutConfig) -> dict:
    setup(cfg.seed)
    horizons = parse_ints(cfg.horizons)
    if not horizons or min(horizons) < 1:
        raise ValueError(f"--horizons must be positive model-step counts, got {cfg.horizons!r}")
    table = load_frame_table(cfg.dataset)
    encoders = build_encoders(split_list(cfg.encoders), device=cfg.device, seed=cfg.seed, with_world_model=True)
    table = resolve_camera(table, encoders, cfg.dataset.camera_key)
    split = held_out_split(encoders, table, cfg.dataset.repo_id, cfg.test_fraction, cfg.seed,
                           cfg.allow_trained_episodes)
    table = load_frame_table(replace(cfg.dataset, camera_key=table.camera_key, episodes=split.test.tolist()))
    logger.info("rolling out on %d held-out episodes of %s (%s)", len(split.test), table.camera_key, split.leak_check)
    results = {}
    for enc in encoders:
        results[enc.label] = evaluate_checkpoint(enc, table, cfg, max(horizons))
        results[enc.label]["mse"] = {str(h): results[enc.label]["mse_per_horizon"][h - 1] for h in horizons}
    out = Path(cfg.output_dir)
    write_json(out / "rollout.json", {"config": {**vars(cfg), "dataset": vars(cfg.dataset)},
                                      "split": {"test_episodes": split.test.tolist(), "leak_check": split.leak_check},
                                      "encoders": {e.label: e.spec for e in encoders}, "results": results})
    rows = [[lab, str(r["num_segments"])] + [f"{r['mse'][str(h)]:.4f}" for h in horizons] for lab, r in results.items()]
    table_md = markdown_table(["Encoder", "segments", *[f"h={h}" for h in horizons]], rows)
    steps = {lab: r["frameskip"] for lab, r in results.items()}
    md = (f"# Open-loop latent rollout MSE\n\nDataset `{cfg.dataset.repo_id}` ({table.root}); context "
          f"{[r['context'] for r in results.values()]} frames, horizons in model steps (frameskip {steps}), "
          f"seed {cfg.seed}; camera `{table.camera_key}`, {len(split.test)} test episodes.\n\nHeld-out check: "
          f"{split.leak_check}.\n\n{table_md}\n")
    (out / "rollout.md").write_text(md)
    series = {lab: (list(range(1, max(horizons) + 1)), r["mse_per_horizon"], None) for lab, r in results.items()}
    line_plot(series, "horizon (model steps)", "latent MSE", out / "rollout.png", "Open-loop rollout error")
    print(table_md)
    print(f"\nwrote {out / 'rollout.json'}, {out / 'rollout.md'}, {out / 'rollout.png'}")
    return results


def main() -> None:
    run_main(rollout, RolloutConfig)


if __name__ == "__main__":
    main()
