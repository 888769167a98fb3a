"""`lerobot-psg-rollout`: open-loop latent rollout MSE vs horizon for several world-model checkpoints.

    lerobot-psg-rollout --encoders=psg=<ckpt>,lewm=<ckpt> --dataset.repo_id=<repo> --dataset.root=<folder> \
        --num_segments=512 --horizons=5,10,15,20,25,30 --output_dir=outputs/rollout

Beside the latent error (in each encoder's own units) it reports the state read back from the predicted latents
(`--state_targets`, default: the probe's named targets of a recorded env), which compares encoders in the state's
units: half of the held-out episodes fit a linear probe on encoded latents, the other half are scored.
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
from lerobot_psg.evaluation.rollout import horizon_mse, predicted_latents, prepare_segments, state_readout
from lerobot_psg.evaluation.split import split_episodes
from lerobot_psg.evaluation.targets import Target, resolve_targets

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
    # Targets read back from the predicted latents by a linear probe: "auto" (the probe's single-latent targets of
    # a recorded env, or every numeric observation key), "none", or a probe spec ("JointPos=observation.state[0:7]").
    state_targets: str = "auto"
    seed: int = 0
    batch_size: int = 64
    device: str = "cpu"


def evaluate_checkpoint(encoder, table, cfg: RolloutConfig, max_horizon: int, targets: list[Target]) -> dict:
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
    pred = torch.cat([predicted_latents(model, latents[b:b + cfg.batch_size], chunk_t[b:b + cfg.batch_size], context)
                      for b in tqdm(range(0, len(starts), cfg.batch_size), desc=f"rollout {encoder.label}",
                                    unit="batch")])
    mse = horizon_mse(pred, latents[:, context:]).tolist()
    result = {"frameskip": wm.frameskip, "context": context, "num_segments": int(len(starts)),
              "mse_per_horizon": mse, "latent_variance": float(latents.var(dim=(0, 1)).mean())}
    if targets:
        readout_result = readout(latents.cpu().numpy(), pred.cpu().numpy(), frames, table, targets, cfg)
        if readout_result is not None:
            result["state_readout"] = readout_result
    return result


def readout(encoded: np.ndarray, pred: np.ndarray, frames: np.ndarray, table, targets: list[Target],
            cfg: RolloutConfig) -> dict | None:
    """Each target read back from the predicted latents (rollout.state_readout), and their mean per horizon;
    None (with a warning) when the default targets cannot be read because the segments lie in one episode."""
    episode = table.episode[frames[:, 0]]
    if len(np.unique(episode)) < 2:
        if cfg.state_targets.strip().lower() == "auto":
            logger.warning("the segments lie in one episode: the state readout (half the episodes fit its probe, "
                           "the other half score it) is skipped")
            return None
        raise ValueError("--state_targets needs segments from at least 2 test episodes (one fits the probe, one "
                         "scores it): hold more episodes out, or pass --state_targets=none")
    fit_episodes, scored_episodes = split_episodes(episode, 0.5, cfg.seed)
    per_target = {t.name: state_readout(encoded, pred, t.values(table)[frames], frames, episode, fit_episodes,
                                        cfg.seed) for t in targets}
    mean = {kind: np.nanmean([r[kind] for r in per_target.values()], axis=0).tolist()
            for kind in ("predicted", "encoded")}
    return {"targets": [t.name for t in targets], "fit_episodes": fit_episodes.tolist(),
            "scored_episodes": scored_episodes.tolist(), "mean_r": mean, "per_target": per_target}


def readout_targets(table, cfg: RolloutConfig) -> list[Target]:
    spec = cfg.state_targets.strip()
    if spec.lower() == "none":
        return []
    single, _, _ = resolve_targets(table, cfg.dataset.repo_id, "auto", None if spec.lower() == "auto" else spec, "")
    return single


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
    targets = readout_targets(table, cfg)
    results = {}
    for enc in encoders:
        results[enc.label] = evaluate_checkpoint(enc, table, cfg, max(horizons), targets)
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
    read = {lab: r["state_readout"] for lab, r in results.items() if "state_readout" in r}
    if read:
        first = next(iter(read.values()))
        rows = [[lab, *[f"{r['mean_r']['predicted'][h - 1]:.3f} / {r['mean_r']['encoded'][h - 1]:.3f}"
                        for h in horizons]] for lab, r in read.items()]
        readout_md = markdown_table(["Encoder", *[f"h={h}" for h in horizons]], rows)
        md += (f"\n## The state read from the rollout\n\nPearson r of a linear probe (fit on the encoded latents of "
               f"{len(first['fit_episodes'])} of the test episodes, scored on the other "
               f"{len(first['scored_episodes'])}), read from the predicted latent / from the encoder's latent of the "
               f"same frame; mean over the targets {first['targets']}.\n\n{readout_md}\n")
        table_md += f"\n\nstate r read from the predicted / the encoded latent:\n\n{readout_md}"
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
