"""Plain dataclasses for the world model, its size presets and the named objective variants.

Everything a consumer needs to rebuild the model (geometry, image preprocessing, latent size, action layout)
lives in :class:`WorldModelConfig`, so a checkpoint's config alone determines how images must be fed to it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# Geometry presets. "lewm" is LeWM's ViT-tiny/14 at 224 px with its 6-block predictor; the others keep the same
# shapes of computation (one CLS latent per frame, causal predictor over 3 frames) at sizes that train on a CPU.
SIZE_PRESETS: dict[str, dict] = {
    "lewm": dict(
        image_size=224, patch_size=14, embed_dim=192, encoder_depth=12, encoder_heads=3,
        projector_hidden=2048, predictor_depth=6, predictor_heads=16, predictor_dim_head=64, predictor_mlp_dim=2048,
    ),
    "small": dict(
        image_size=96, patch_size=12, embed_dim=192, encoder_depth=6, encoder_heads=3,
        projector_hidden=1024, predictor_depth=4, predictor_heads=8, predictor_dim_head=32, predictor_mlp_dim=768,
    ),
    "cpu": dict(
        image_size=64, patch_size=8, embed_dim=128, encoder_depth=4, encoder_heads=4,
        projector_hidden=512, predictor_depth=2, predictor_heads=4, predictor_dim_head=32, predictor_mlp_dim=512,
    ),
    "tiny": dict(
        image_size=32, patch_size=8, embed_dim=32, encoder_depth=2, encoder_heads=2,
        projector_hidden=64, predictor_depth=1, predictor_heads=2, predictor_dim_head=16, predictor_mlp_dim=64,
    ),
}

# The geometry every size preset sets, and its encoder part: what a consumer of the encoder alone (the policy)
# copies from a checkpoint.
GEOMETRY_FIELDS = tuple(SIZE_PRESETS["lewm"])
ENCODER_GEOMETRY_FIELDS = ("image_size", "patch_size", "embed_dim", "encoder_depth", "encoder_heads",
                           "projector_hidden")

VARIANTS_DIR = Path(__file__).parent / "variants"


@dataclass
class ObjectiveConfig:
    """Which loss terms a variant trains with, and their weights (paper Sec. 3.4)."""

    use_state: bool = True  # L_static: state head on every z_t
    horizons: list[int] = field(default_factory=lambda: [1, 2, 3])  # L_dynamic horizons k; [] disables it
    use_idm: bool = False  # LeWM-ActionIDM baseline: (z_t, z_{t+1}) -> a_t
    sigreg_weight: float = 0.09
    grounding_weight: float = 0.1  # shared by L_static, L_dynamic and (for the baseline) L_idm

    def validate(self, num_frames: int) -> None:
        bad = [k for k in self.horizons if not 1 <= k <= num_frames - 1]
        if bad:
            raise ValueError(f"horizons {bad} are outside 1..{num_frames - 1} for a window of {num_frames} frames")
        if len(set(self.horizons)) != len(self.horizons):
            raise ValueError(f"horizons must be distinct, got {self.horizons}")


def variant_names() -> list[str]:
    return sorted(p.stem for p in VARIANTS_DIR.glob("*.json"))


def load_variant(name: str, num_frames: int = 4) -> ObjectiveConfig:
    """Read a named preset (``configs/variants/<name>.json``). ``endpoint`` means k = T-1 for any T."""
    path = VARIANTS_DIR / f"{name}.json"
    if not path.is_file():
        raise ValueError(f"Unknown variant {name!r}. Choose one of: {', '.join(variant_names())}")
    raw = json.loads(path.read_text())
    horizons = raw.get("horizons", "all")
    if horizons == "all":
        raw["horizons"] = list(range(1, num_frames))
    elif horizons == "endpoint":
        raw["horizons"] = [num_frames - 1]
    known = {f.name for f in fields(ObjectiveConfig)}
    unknown = set(raw) - known - {"description"}
    if unknown:
        raise ValueError(f"variant file {path} has unknown keys {sorted(unknown)}")
    obj = ObjectiveConfig(**{k: v for k, v in raw.items() if k in known})
    obj.validate(num_frames)
    return obj


@dataclass
class WorldModelConfig:
    # encoder (ViT, CLS token, BatchNorm projector)
    image_size: int = 64
    patch_size: int = 8
    in_channels: int = 3
    embed_dim: int = 128  # also the latent size D
    encoder_depth: int = 4
    encoder_heads: int = 4
    projector_hidden: int = 512
    image_mean: tuple[float, ...] = IMAGENET_MEAN
    image_std: tuple[float, ...] = IMAGENET_STD
    # predictor (causal transformer, AdaLN-zero action conditioning)
    num_frames: int = 4  # T = C + 1
    predictor_depth: int = 2
    predictor_heads: int = 4
    predictor_dim_head: int = 32
    predictor_mlp_dim: int = 512
    predictor_dropout: float = 0.1
    # actions: one chunk of `frameskip` raw actions per model step
    action_dim: int = 14
    frameskip: int = 5
    action_smoothed_dim: int = 10
    # grounding targets
    state_dim: int = 14
    joint_dim: int = 14
    grounding_hidden: int = 256
    # regularizer
    sigreg_num_proj: int = 1024
    sigreg_knots: int = 17
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)

    @property
    def context_frames(self) -> int:
        return self.num_frames - 1

    @property
    def action_chunk_dim(self) -> int:
        return self.frameskip * self.action_dim

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "WorldModelConfig":
        d = dict(d)
        obj = d.pop("objective", None)
        known = {f.name for f in fields(cls)}
        cfg = cls(**{k: (tuple(v) if k in ("image_mean", "image_std") else v) for k, v in d.items() if k in known})
        if obj is not None:
            cfg.objective = ObjectiveConfig(**obj)
        return cfg
