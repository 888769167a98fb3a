"""Frozen encoders to compare, built from one spec string each.

  <path or org/name>           a psg_world_model checkpoint (pretrained_model/ folder, lerobot-train output dir,
                               or Hub repo id): its encoder, with its own saved image preprocessing
  random:<size or checkpoint>  the same ViT + projector, randomly initialized (the floor of every probe)
  timm:<model>[@<weights>]     a frozen timm backbone (e.g. timm:vit_small_patch14_dinov2.lvd142m); weights from a
                               local .safetensors/.pth file, `@hub` for the Hub, or none (random init)
  pixels:<side>                raw pixels resized to side x side, flattened (a no-learning reference)
Any spec may be prefixed by `label=` to name its column in the tables.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

SPEC_HELP = ("an encoder spec is a psg_world_model checkpoint (folder or Hub repo id), random:<size|checkpoint>, "
             "timm:<model>[@<weights file>|@hub] or pixels:<side>, optionally prefixed by 'label='")


@dataclass
class FrozenEncoder:
    label: str
    spec: str
    module: nn.Module
    world_model: nn.Module | None = None  # set for checkpoints: the predictor is needed by the rollout check
    facts: object | None = None  # checkpoints: pretrain.loading.CheckpointFacts (camera, frameskip, training data)

    @torch.no_grad()
    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) uint8 or [0, 1] float -> (N, D) float."""
        return self.module(images).float()


class ResizedTimmBackbone(nn.Module):
    def __init__(self, model: nn.Module, image_size: int):
        super().__init__()
        self.model, self.image_size = model, image_size
        cfg = getattr(model, "pretrained_cfg", {}) or {}
        self.register_buffer("mean", torch.tensor(cfg.get("mean", (0.485, 0.456, 0.406))).view(1, -1, 1, 1))
        self.register_buffer("std", torch.tensor(cfg.get("std", (0.229, 0.224, 0.225))).view(1, -1, 1, 1))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", antialias=True)
        return self.model((x - self.mean) / self.std)


class RawPixels(nn.Module):
    def __init__(self, side: int):
        super().__init__()
        self.side = side

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        return F.interpolate(x, size=(self.side, self.side), mode="area").flatten(1)


def _label_and_spec(item: str) -> tuple[str, str]:
    item = item.strip()
    head, sep, rest = item.partition("=")
    if sep and "/" not in head and ":" not in head:
        return head, rest
    return _default_label(item), item


def _default_label(spec: str) -> str:
    if spec.startswith(("random:", "timm:", "pixels:")):
        return spec.split("@")[0]
    p = Path(spec)
    if p.exists():
        try:
            from lerobot_psg.pretrain.loading import load_config

            return load_config(p)[0].variant
        except Exception:  # the label is cosmetic; loading reports real problems later
            return p.name
    return spec


def _random_world_model_encoder(what: str, seed: int):
    from lerobot_psg.world_model import SIZE_PRESETS, WorldModelConfig
    from lerobot_psg.world_model.encoder import ImageEncoder

    torch.manual_seed(seed)
    if what in SIZE_PRESETS:
        return ImageEncoder(WorldModelConfig(**SIZE_PRESETS[what]))
    from lerobot_psg.pretrain.loading import load_config

    config, _ = load_config(what)
    return ImageEncoder(config.to_world_model_config())


def _timm_backbone(what: str, image_size: int, seed: int) -> nn.Module:
    import timm

    name, _, weights = what.partition("@")
    torch.manual_seed(seed)
    kwargs = dict(pretrained=weights == "hub", num_classes=0)
    try:
        model = timm.create_model(name, img_size=image_size, **kwargs)
    except TypeError:  # not a ViT: no img_size argument, the input is resized anyway
        model = timm.create_model(name, **kwargs)
    if weights and weights != "hub":
        path = Path(weights).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"timm weights file {path} does not exist")
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(path)
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
        state = {k: v for k, v in state.items() if not k.startswith("head.")}
        if "pos_embed" in state and state["pos_embed"].shape != model.pos_embed.shape:
            from timm.layers import resample_abs_pos_embed

            prefix = 0 if getattr(model, "no_embed_class", False) else getattr(model, "num_prefix_tokens", 1)
            state["pos_embed"] = resample_abs_pos_embed(state["pos_embed"], model.patch_embed.grid_size,
                                                        num_prefix_tokens=prefix)
        model.load_state_dict(state, strict=False)
    return ResizedTimmBackbone(model, image_size)


def build_encoder(item: str, device: str = "cpu", timm_image_size: int = 224, seed: int = 0,
                  with_world_model: bool = False) -> FrozenEncoder:
    label, spec = _label_and_spec(item)
    world_model = facts = None
    try:
        if spec.startswith("random:"):
            module = _random_world_model_encoder(spec.removeprefix("random:"), seed)
        elif spec.startswith("timm:"):
            module = _timm_backbone(spec.removeprefix("timm:"), timm_image_size, seed)
        elif spec.startswith("pixels:"):
            module = RawPixels(int(spec.removeprefix("pixels:")))
        else:
            from lerobot_psg.pretrain.loading import load_world_model, read_checkpoint

            facts = read_checkpoint(spec)
            world_model = load_world_model(spec, device)
            module = world_model.encoder
    except Exception as e:
        raise ValueError(f"encoder {item!r} could not be built: {type(e).__name__}: {str(e).rstrip('.')}. Expected "
                         f"{SPEC_HELP}.") from e
    if with_world_model and world_model is None:
        raise ValueError(f"encoder {item!r} has no predictor; the rollout check needs psg_world_model checkpoints")
    module = module.to(device).eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return FrozenEncoder(label, spec, module, world_model, facts)


def build_encoders(items: list[str], **kwargs) -> list[FrozenEncoder]:
    encoders = [build_encoder(i, **kwargs) for i in items if i.strip()]
    labels = [e.label for e in encoders]
    dupes = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dupes:
        for k, e in enumerate(encoders):
            if e.label in dupes:
                e.label = f"{e.label}#{k}"
    if not encoders:
        raise ValueError(f"no encoders given; pass --encoders=<spec>,<spec>,... where {SPEC_HELP}")
    return encoders


@torch.no_grad()
def embed_all(encoders: list[FrozenEncoder], batches, total: int, device: str = "cpu") -> dict[str, np.ndarray]:
    """Run every encoder over the same stream of image batches (decoded once). Returns label -> (N, D)."""
    out: dict[str, list[np.ndarray]] = {e.label: [] for e in encoders}
    with tqdm(total=total, desc="embedding frames", unit="frame") as bar:
        for images in batches:
            images = images.to(device)
            for e in encoders:
                out[e.label].append(e.embed(images).cpu().numpy().astype(np.float64))
            bar.update(len(images))
    return {k: np.concatenate(v) for k, v in out.items()}
