"""`lerobot-psg-probe`: identifiability probes (paper Tables 1-2) for several frozen encoders side by side.

    lerobot-psg-probe --encoders=psg=<ckpt>,lewm=<ckpt>,random:small,timm:vit_small_patch14_dinov2.lvd142m \
        --dataset.repo_id=<repo> --dataset.root=<folder> --output_dir=outputs/probe
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_psg.evaluation.common_cli import run_main, setup, split_list
from lerobot_psg.evaluation.dataset import DatasetArgs, iterate_images, load_frame_table
from lerobot_psg.evaluation.encoders import build_encoders, embed_all
from lerobot_psg.evaluation.probe_eval import run_probes
from lerobot_psg.evaluation.report import probe_bar_chart, probe_tables, write_json
from lerobot_psg.evaluation.held_out import held_out_split, resolve_camera, resolve_stride

logger = logging.getLogger(__name__)


@dataclass
class ProbeConfig:
    encoders: str = ""  # comma-separated encoder specs (see lerobot_psg.evaluation.encoders)
    dataset: DatasetArgs = field(default_factory=DatasetArgs)
    output_dir: str = "outputs/probe"
    # 'auto' (named defaults of the recorded env the dataset comes from, else generic), 'generic', or an env name
    probe_set: str = "auto"
    single: str | None = None  # override the single-latent targets, e.g. "JointPos=observation.state[0:7];EE=observation.ee_pos"
    pair: str | None = None  # override the pairwise targets, e.g. "Action=action;JointVel=observation.joint_vel"
    pair_stride: int | None = None  # pairs are (z_t, z_{t+s}); None: the checkpoints' frameskip (one model step)
    test_fraction: float = 0.2
    # Score on episodes an encoder was pretrained on anyway (refused by default; written into the report).
    allow_trained_episodes: bool = False
    seed: int = 0
    mlp_steps: int = 2000
    mlp_hidden: int = 256
    batch_size: int = 64
    device: str = "cpu"
    timm_image_size: int = 224


def probe(cfg: ProbeConfig) -> dict:
    setup(cfg.seed)
    from lerobot_psg.evaluation.targets import resolve_targets

    table = load_frame_table(cfg.dataset)
    single, pair, probe_set = resolve_targets(table, cfg.dataset.repo_id, cfg.probe_set, cfg.single, cfg.pair)
    encoders = build_encoders(split_list(cfg.encoders), device=cfg.device, timm_image_size=cfg.timm_image_size,
                              seed=cfg.seed)
    table = resolve_camera(table, encoders, cfg.dataset.camera_key)
    stride = resolve_stride(encoders, cfg.pair_stride)
    split = held_out_split(encoders, table, cfg.dataset.repo_id, cfg.test_fraction, cfg.seed,
                           cfg.allow_trained_episodes)
    train_ids, test_ids = split.train, split.test
    logger.info("%d frames of %s, %d train / %d test episodes (%s), pair stride %d, targets: %s | %s", len(table),
                table.camera_key, len(train_ids), len(test_ids), split.leak_check, stride,
                [t.name for t in single], [t.name for t in pair])
    latents = embed_all(encoders, iterate_images(table, cfg.dataset.repo_id, batch_size=cfg.batch_size), len(table),
                        cfg.device)
    results = run_probes(latents, table, single, pair, train_ids, test_ids, stride, cfg.mlp_steps,
                         cfg.mlp_hidden, cfg.seed)
    out = Path(cfg.output_dir)
    payload = {
        "config": {**vars(cfg), "dataset": vars(cfg.dataset)},
        "probe_set": probe_set,
        "encoders": {e.label: e.spec for e in encoders},
        "targets": {"single": [vars(t) for t in single], "pair": [vars(t) for t in pair]},
        "split": {"train_episodes": train_ids.tolist(), "test_episodes": test_ids.tolist(),
                  "leak_check": split.leak_check},
        "camera": table.camera_key, "pair_stride": stride,
        "results": results,
    }
    write_json(out / "probes.json", payload)
    md = (f"# Identifiability probes\n\nDataset `{cfg.dataset.repo_id}` ({table.root}), {len(table)} frames, "
          f"camera `{table.camera_key}`, {len(train_ids)} train / {len(test_ids)} test episodes (seed {cfg.seed}), "
          f"pair stride {stride}.\n\nHeld-out check: {split.leak_check}."
          f"\n\n{probe_tables(results, 'r')}\n\n{probe_tables(results, 'r2')}\n")
    (out / "probes.md").write_text(md)
    probe_bar_chart(results, out / "probes.png")
    print(probe_tables(results, "r"))
    print(f"\nwrote {out / 'probes.json'}, {out / 'probes.md'}, {out / 'probes.png'}")
    return payload


def main() -> None:
    run_main(probe, ProbeConfig)


if __name__ == "__main__":
    main()
