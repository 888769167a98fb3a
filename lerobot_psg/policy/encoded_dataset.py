"""A LeRobotDataset of frozen-encoder outputs, so that `lerobot-train --policy.type=psg_jepa` trains the head
without decoding a video frame or running the ViT.

    lerobot-psg-encode --encoder=outputs/wm_psg --visual_readout=patches \\
        --dataset.repo_id=local/tc --dataset.root=data/tc --output_root=data/tc_encoded
    lerobot-train --policy.type=psg_jepa --policy.encoder_path=outputs/wm_psg --policy.freeze_encoder=true \\
        --policy.readout.type=patches --dataset.repo_id=local/tc_encoded --dataset.root=data/tc_encoded ...

The encoded dataset has every numeric feature and the episodes and tasks of its source, and, per camera, the
encoder's output for each frame as `observation.encoded.<camera>` (the projected CLS latent for
`--visual_readout=cls`, the ViT's tokens for `patches`, the latent and a thumbnail of the frame for
`cls_pixels`), plus `meta/psg_encoded.json`: the encoder, the readout and
each camera's image shape. With a frozen encoder (weights and BatchNorm statistics fixed) and no image augmentation,
those outputs are exactly what the policy computes from the images in training, so training on them is the same
optimization at a fraction of the cost (`tests/test_encoded_dataset.py` checks a batch of each against the other).
A policy trained this way is an ordinary image policy: its config lists the cameras, not the encoded keys, and
`lerobot-eval` runs it on camera frames.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lerobot_psg.errors import PSGConfigError
from lerobot_psg.policy.encoded_format import ENCODED_META, IMAGE_PREFIX, chw, encoded_key
from lerobot_psg.policy.readout import Readout, make_readout

# Columns LeRobot writes itself for every frame.
BOOKKEEPING = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


@torch.no_grad()
def encode_table(encoder, readout: Readout, table, cameras: list[str], repo_id: str, batch_size: int = 128,
                 dtype: torch.dtype = torch.float32, device: str = "cpu", progress: bool = True) -> torch.Tensor:
    """`readout.encode` of every frame of `table` (an `evaluation.dataset.FrameTable`), per camera:
    (N, cameras, ...). The images go in as stored: the encoder resizes and normalizes them itself."""
    from lerobot_psg.evaluation.dataset import iterate_images

    per_camera = []
    for cam in cameras:
        chunks = []
        for images in tqdm(iterate_images(replace(table, camera_key=cam), repo_id, batch_size=batch_size),
                           total=-(-len(table) // batch_size), desc=f"encoding {cam}", unit="batch",
                           disable=not progress):
            chunks.append(readout.encode(encoder, images.to(device)).to("cpu", dtype))
        per_camera.append(torch.cat(chunks))
    return torch.stack(per_camera, dim=1)


def readout_flags(encode: dict) -> tuple[list[str], list[str]]:
    """A pipeline preset's "encode" section (configs/policy/*.json: {"visual_readout": ..., ["thumbnail_size": N],
    ["cameras": [...]]}) -> (the lerobot-psg-encode flags, the lerobot-train --policy flags that train a head on that
    encoding: --policy.readout.type, --policy.readout.thumbnail_size). The section is the one place a preset states
    its readout and, when the head reads more cameras than the encoder was pretrained on, the cameras (the head then
    reads every encoded one). Its keys are lerobot-psg-encode's flags (and the keys of meta/psg_encoded.json)."""
    readout = encode["visual_readout"]
    encode_args, policy_args = [f"--visual_readout={readout}"], [f"--policy.readout.type={readout}"]
    if encode.get("cameras"):
        encode_args.append(f"--cameras={','.join(encode['cameras'])}")
    if "thumbnail_size" in encode:
        encode_args.append(f"--thumbnail_size={encode['thumbnail_size']}")
        policy_args.append(f"--policy.readout.thumbnail_size={encode['thumbnail_size']}")
    return encode_args, policy_args


def write_encoded_dataset(encoder_path: str, visual_readout: str, repo_id: str, root: str | Path, output_root: Path,
                          cameras: list[str] | None = None, episodes: list[int] | None = None,
                          output_repo_id: str | None = None, batch_size: int = 128, overwrite: bool = False,
                          device: str = "cpu", thumbnail_size: int = 32) -> Path:
    """Encode every frame of the source dataset (selected episodes) and write the encoded dataset.
    `thumbnail_size`: the side of the frame thumbnail that readout "cls_pixels" stores after the latent."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_psg.evaluation.dataset import DatasetArgs, load_frame_table
    from lerobot_psg.pretrain.loading import load_encoder, read_checkpoint

    readout = make_readout(visual_readout, thumbnail_size=thumbnail_size)
    from lerobot_psg.staging import refuse_existing, staged_dir

    output_root = Path(output_root)
    refuse_existing(output_root, overwrite)  # now, before the encoding; an old dataset is replaced only at the end
    facts = read_checkpoint(encoder_path)
    encoder = load_encoder(facts.path, device)
    source = LeRobotDatasetMetadata(repo_id, root=root)
    image_keys = [k for k, f in source.features.items() if f["dtype"] in ("image", "video")]
    cameras = cameras or [facts.camera_key or image_keys[0]]
    cameras = [c if c.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + c for c in cameras]
    missing = [c for c in cameras if c not in image_keys]
    if missing:
        raise ValueError(f"camera(s) {missing} are not in {root} (cameras: {image_keys}); pass --cameras=...")
    table = load_frame_table(DatasetArgs(repo_id=repo_id, root=str(root), camera_key=cameras[0], episodes=episodes))
    numeric = [k for k, f in source.features.items()
               if f["dtype"] not in ("image", "video", "string") and k not in BOOKKEEPING]

    with torch.no_grad():
        probe = readout.encode(encoder, torch.zeros(1, *chw(source.features[cameras[0]]), device=device))
    features = {k: dict(source.features[k]) for k in numeric}
    for cam in cameras:
        features[encoded_key(cam)] = {"dtype": "float32", "shape": (int(probe[0].numel()),), "names": None}

    t0 = time.time()
    encoded = encode_table(encoder, readout, table, cameras, repo_id, batch_size, device=device).flatten(2).numpy()
    per_camera = {cam: encoded[:, i] for i, cam in enumerate(cameras)}
    # Each column in its feature's own dtype: LeRobot refuses a bool `next.done` written as float32.
    columns = {k: table.column(k).astype(np.dtype(features[k]["dtype"])) for k in numeric}
    tasks = source.episodes["tasks"]

    starts = np.r_[0, np.flatnonzero(np.diff(table.episode)) + 1, len(table)]
    # Written whole or not at all: a failure (or Ctrl-C) leaves no dataset without its psg_encoded.json.
    with staged_dir(output_root, overwrite) as staging:
        out = LeRobotDataset.create(repo_id=output_repo_id or f"{repo_id}_encoded", fps=source.fps,
                                    features=features, root=staging, robot_type=source.robot_type, use_videos=False)
        try:
            for a, b in tqdm(list(zip(starts[:-1], starts[1:])), desc="writing episodes", unit="ep"):
                ep = int(table.episode[a])
                task = tasks[ep][0] if tasks[ep] else ""
                for t in range(a, b):
                    frame = {k: v[t].reshape(features[k]["shape"]) for k, v in columns.items()}
                    frame.update({encoded_key(c): per_camera[c][t] for c in cameras})
                    out.add_frame({**frame, "task": task})
                out.save_episode()
        finally:
            out.finalize()
        meta = {
            "encoder": str(facts.path), "encoder_variant": facts.config.variant, **readout.stored(),
            "output_shape": list(probe.shape[1:]), "cameras": {c: list(chw(source.features[c])) for c in cameras},
            "source": {"repo_id": repo_id, "root": str(Path(root).resolve()), "episodes": episodes},
            "seconds": round(time.time() - t0, 1),
        }
        (staging / ENCODED_META).write_text(json.dumps(meta, indent=2))
    print(f"[lerobot-psg-encode] {len(table)} frames of {len(starts) - 1} episodes, {cameras} -> {readout.output} "
          f"{tuple(probe.shape[1:])} per frame, {meta['seconds']:.0f} s -> {output_root}")
    return output_root


def argument_parser() -> argparse.ArgumentParser:
    """lerobot-psg-encode's flags (a driver that builds its command can check it against them)."""
    p = argparse.ArgumentParser(prog="lerobot-psg-encode", description=__doc__.split("\n\n")[0])
    p.add_argument("--encoder", required=True, help="psg_world_model checkpoint (folder or Hub repo id)")
    p.add_argument("--visual_readout", default="cls",
                   help="cls (the latent z), patches (the ViT tokens) or cls_pixels (z and a frame thumbnail): "
                        "the policy's --policy.readout.type")
    p.add_argument("--thumbnail_size", type=int, default=32,
                   help="with --visual_readout=cls_pixels: the thumbnail's side in pixels (the policy's "
                        "--policy.readout.thumbnail_size)")
    p.add_argument("--dataset.repo_id", dest="repo_id", required=True)
    p.add_argument("--dataset.root", dest="root", default=None)
    p.add_argument("--dataset.episodes", dest="episodes", default=None, help="e.g. [0,1,2] (default: all)")
    p.add_argument("--cameras", default=None, help="comma-separated (default: the encoder's camera)")
    p.add_argument("--output_root", required=True, type=Path)
    p.add_argument("--output_repo_id", default=None)
    p.add_argument("--batch_size", type=int, default=128)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--device", default="cpu")
    return p


def main(argv=None) -> None:
    a = argument_parser().parse_args(argv)
    episodes = json.loads(a.episodes) if a.episodes else None
    try:
        write_encoded_dataset(a.encoder, a.visual_readout, a.repo_id, a.root, a.output_root,
                              a.cameras.split(",") if a.cameras else None, episodes, a.output_repo_id,
                              a.batch_size, a.overwrite, a.device, a.thumbnail_size)
    except (ValueError, PSGConfigError, FileExistsError, FileNotFoundError) as e:
        print(f"lerobot-psg-encode: error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
