"""How much of a frozen-encoder head's visual input each part carries: the latent against the thumbnail.

    python benchmarks/head_input_scale.py <encoded dataset> [<encoded dataset> ...]

Each argument is a `lerobot-psg-encode` dataset written with `--visual_readout=cls_pixels`. psg_jepa reads those
features unnormalized: VISUAL is IDENTITY in `lerobot_psg.presets.encoder_normalization_mapping`. So the spread of
each part across the frames is the scale at which the head first sees it.

For the latent part and the thumbnail part of every camera, this prints:
- the per-dimension standard deviation over the frames (mean, min, max);
- the latent's share of the input's total variance;
- the same share once each dimension is z-scored as `--policy.head.normalize_visual=true` does (a dimension's
  standard deviation floored at `lerobot_psg.policy.head.MIN_STD`: the static pixels stay near 0).

With `--probe`, it also asks what each part knows: a ridge probe (lerobot_psg.evaluation.probes.RidgeProbe, its
alpha cross-validated over training episodes) from the latent part, and from the thumbnail part, to the object's
position (the first 3 values of observation.environment_state, a label only a simulator writes; the policy never
reads it here) and to the robot state, fit on 80% of the episodes and scored on the other 20% (every
`--frame_stride`-th frame). It prints Pearson r and the object's mean absolute error per axis in cm.

The encoder column is the checkpoint config's variant. A random-init encoder is an untrained checkpoint, so it shows
its config's variant.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_psg.evaluation.metrics import pearson_r
from lerobot_psg.evaluation.probes import RidgeProbe
from lerobot_psg.evaluation.split import split_episodes
from lerobot_psg.policy.encoded_format import encoded_key, read_encoded_meta
from lerobot_psg.policy.head import MIN_STD
from lerobot_psg.policy.readout import PixelsReadout
from lerobot_psg.pretrain.statistics import read_columns
from lerobot_psg.sim.features import ENV_STATE_KEY


def visual_parts(root: Path):
    """(meta, [(camera, latent, thumbnail)]) of the cls_pixels encoding at `root`: each camera's head input split
    into the latent and the thumbnail."""
    meta = read_encoded_meta(root)
    if meta.get("visual_readout") != "cls_pixels":
        raise SystemExit(f"{root}: not a cls_pixels encoding (meta/psg_encoded.json says "
                         f"{meta.get('visual_readout')!r}); encode it with lerobot-psg-encode --visual_readout=cls_pixels")
    parts = []
    for camera, (channels, _, _) in meta["cameras"].items():
        key = encoded_key(camera)
        x = read_columns(root, [key])[key].astype(np.float32)
        latent_dim = x.shape[1] - PixelsReadout(meta["thumbnail_size"]).thumbnail_values(channels)
        parts.append((camera, x[:, :latent_dim], x[:, latent_dim:]))
    return meta, parts


def input_scale(root: Path, encoding=None) -> list[dict]:
    """One row per camera of the encoded dataset at `root` (`encoding`: its `visual_parts`, when already read)."""
    meta, parts = encoding or visual_parts(root)
    rows = []
    for camera, latent, pixels in parts:
        latent_std, pixels_std = latent.std(0, dtype=np.float64), pixels.std(0, dtype=np.float64)
        std = np.concatenate([latent_std, pixels_std])
        z_var = (std / np.maximum(std, MIN_STD)) ** 2  # each dimension's variance once z-scored
        rows.append({"dataset": str(root), "camera": camera, "frames": len(latent),
                     "encoder": meta.get("encoder_variant"), "latent_std": latent_std, "thumbnail_std": pixels_std,
                     "latent_share": (latent_std ** 2).sum() / (std ** 2).sum(),
                     "latent_share_z_scored": z_var[:len(latent_std)].sum() / z_var.sum()})
    return rows


def what_each_part_knows(root: Path, frame_stride: int = 3, seed: int = 0, encoding=None) -> list[dict]:
    """One row per camera and part (latent, thumbnail): held-out ridge probes to the object's position and the robot
    state (module docstring; `encoding`: the dataset's `visual_parts`, when already read)."""
    meta, parts = encoding or visual_parts(root)
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    if ENV_STATE_KEY not in features:
        raise SystemExit(f"{root}: no {ENV_STATE_KEY} to probe for; --probe needs demos recorded with it "
                         "(lerobot-psg-record --env_state)")
    columns = read_columns(root, [ENV_STATE_KEY, "observation.state", "episode_index"])
    keep = np.arange(len(columns["episode_index"])) % frame_stride == 0
    episodes = np.asarray(columns["episode_index"]).reshape(-1)[keep]
    train_ids, test_ids = split_episodes(episodes, 0.2, seed)
    train, test = np.isin(episodes, train_ids), np.isin(episodes, test_ids)
    targets = {"object position": np.asarray(columns[ENV_STATE_KEY], np.float32)[keep, :3],
               "robot state": np.asarray(columns["observation.state"], np.float32)[keep]}
    rows = []
    for camera, latent, pixels in parts:
        for part, x in (("latent", latent[keep]), ("thumbnail", pixels[keep])):
            row = {"dataset": str(root), "encoder": meta.get("encoder_variant"), "camera": camera, "part": part,
                   "frames": int(keep.sum()), "test_episodes": len(test_ids)}
            for name, y in targets.items():
                pred = RidgeProbe(seed=seed).fit(x[train], y[train], episodes[train]).predict(x[test])
                row[name] = {"r": float(pearson_r(pred, y[test])),
                             "mae_cm": (np.abs(pred - y[test]).mean(0) * 100).tolist()}
            rows.append(row)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("roots", type=Path, nargs="+", help="lerobot-psg-encode datasets (cls_pixels)")
    p.add_argument("--probe", action="store_true",
                   help="also probe each part for the object's position and the robot state (held-out episodes)")
    p.add_argument("--frame_stride", type=int, default=3, help="--probe: every N-th frame (default 3)")
    a = p.parse_args()
    print("| encoded dataset | encoder's variant | camera | frames | latent std per dim: mean (min-max) | thumbnail std per dim: "
          "mean (min-max) | latent's share of the variance | the same, z-scored |")
    print("|---|---|---|---|---|---|---|---|")
    probes = []
    for root in a.roots:
        encoding = visual_parts(root)  # read once per dataset (the largest cost here) for both tables
        if a.probe:
            probes += what_each_part_knows(root, a.frame_stride, encoding=encoding)
        for r in input_scale(root, encoding):
            ls, ts = r["latent_std"], r["thumbnail_std"]
            print(f"| `{r['dataset']}` | {r['encoder']} | {r['camera']} | {r['frames']} | {ls.mean():.3f} "
                  f"({ls.min():.3f}-{ls.max():.3f}) | {ts.mean():.3f} ({ts.min():.3f}-{ts.max():.3f}) | "
                  f"{r['latent_share']:.2%} | {r['latent_share_z_scored']:.2%} |")

    if not a.probe:
        return
    print("\n| encoded dataset | encoder's variant | camera | part | object position: r | object position: mean abs. "
          "error x, y, z (cm) | robot state: r |")
    print("|---|---|---|---|---|---|---|")
    for r in probes:
        obj = r["object position"]
        print(f"| `{r['dataset']}` | {r['encoder']} | {r['camera']} | {r['part']} | {obj['r']:.3f} | "
              f"{', '.join(f'{e:.2f}' for e in obj['mae_cm'])} | {r['robot state']['r']:.3f} |")


if __name__ == "__main__":
    main()
