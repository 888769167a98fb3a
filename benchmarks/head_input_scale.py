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

The encoder column is the checkpoint config's variant. A random-init encoder is an untrained checkpoint, so it shows
its config's variant.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from lerobot_psg.policy.encoded_format import encoded_key, read_encoded_meta
from lerobot_psg.policy.head import MIN_STD
from lerobot_psg.policy.readout import PixelsReadout
from lerobot_psg.pretrain.statistics import read_columns


def input_scale(root: Path) -> list[dict]:
    """One row per camera of the encoded dataset at `root`."""
    meta = read_encoded_meta(root)
    if meta.get("visual_readout") != "cls_pixels":
        raise SystemExit(f"{root}: not a cls_pixels encoding (meta/psg_encoded.json says "
                         f"{meta.get('visual_readout')!r}); encode it with lerobot-psg-encode --visual_readout=cls_pixels")
    rows = []
    for camera, (channels, _, _) in meta["cameras"].items():
        key = encoded_key(camera)
        x = read_columns(root, [key, "index"])[key].astype(np.float32)
        latent_dim = x.shape[1] - PixelsReadout(meta["thumbnail_size"]).thumbnail_values(channels)
        latent, pixels = x[:, :latent_dim], x[:, latent_dim:]
        std = x.std(0, dtype=np.float64)
        z_var = (std / np.maximum(std, MIN_STD)) ** 2  # each dimension's variance once z-scored
        rows.append({"dataset": str(root), "camera": camera, "frames": len(x), "encoder": meta.get("encoder_variant"),
                     "latent_std": latent.std(0, dtype=np.float64), "thumbnail_std": pixels.std(0, dtype=np.float64),
                     "latent_share": latent.var(0, dtype=np.float64).sum() / x.var(0, dtype=np.float64).sum(),
                     "latent_share_z_scored": z_var[:latent_dim].sum() / z_var.sum()})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("roots", type=Path, nargs="+", help="lerobot-psg-encode datasets (cls_pixels)")
    a = p.parse_args()
    print("| encoded dataset | encoder's variant | camera | frames | latent std per dim: mean (min-max) | thumbnail std per dim: "
          "mean (min-max) | latent's share of the variance | the same, z-scored |")
    print("|---|---|---|---|---|---|---|---|")
    for root in a.roots:
        for r in input_scale(root):
            ls, ts = r["latent_std"], r["thumbnail_std"]
            print(f"| `{r['dataset']}` | {r['encoder']} | {r['camera']} | {r['frames']} | {ls.mean():.3f} "
                  f"({ls.min():.3f}-{ls.max():.3f}) | {ts.mean():.3f} ({ts.min():.3f}-{ts.max():.3f}) | "
                  f"{r['latent_share']:.2%} | {r['latent_share_z_scored']:.2%} |")


if __name__ == "__main__":
    main()
