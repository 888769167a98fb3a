"""Load a pretraining-stage checkpoint (the `pretrained_model/` folder lerobot-train writes, or a Hub repo with
the same files) as a world model or just its encoder."""

from __future__ import annotations

import copy
import functools
import json
from dataclasses import dataclass
from pathlib import Path

import torch
from huggingface_hub import snapshot_download
from safetensors import safe_open
from safetensors.torch import load_file

from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
from lerobot_psg.world_model.encoder import ImageEncoder
from lerobot_psg.world_model.model import WorldModel

CHECKPOINT_FILES = ("config.json", "model.safetensors")
TRAIN_CONFIG_FILE = "train_config.json"  # written by lerobot-train beside the model: what it was trained on


@dataclass(frozen=True)
class CheckpointFacts:
    """What a psg_world_model checkpoint tells its consumers (the policy, the evaluation commands): geometry,
    camera, frameskip and normalization in `config`, and the data it was trained on. Read once by
    `read_checkpoint`."""

    path: Path  # the resolved pretrained_model/ folder
    config: PSGWorldModelConfig
    training_dataset: dict | None  # train_config.json's `dataset` (repo_id, root, episodes, eval_split), if any

    @property
    def camera_key(self) -> str | None:
        return self.config.camera_key

    @property
    def frameskip(self) -> int:
        return int(self.config.frameskip)


def resolve_checkpoint_dir(path_or_repo: str | Path, revision: str | None = None) -> Path:
    """A local `pretrained_model/` dir, a checkpoint step dir, a lerobot-train output dir (its last checkpoint),
    or a Hub repo id (downloaded, or read from the HF cache when HF_HUB_OFFLINE=1)."""
    p = Path(path_or_repo).expanduser()
    if p.is_dir():
        for cand in (p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"):
            if all((cand / f).is_file() for f in CHECKPOINT_FILES):
                return cand
        raise FileNotFoundError(f"{p} holds no {' + '.join(CHECKPOINT_FILES)} (looked in ., pretrained_model/ and "
                                "checkpoints/last/pretrained_model/)")
    if p.exists() or str(path_or_repo).startswith((".", "/", "~")) or str(path_or_repo).count("/") != 1:
        raise FileNotFoundError(f"{path_or_repo!s} is neither a checkpoint folder nor a Hub repo id (org/name)")
    return Path(snapshot_download(str(path_or_repo), revision=revision, allow_patterns=list(CHECKPOINT_FILES)))


def read_checkpoint(path_or_repo: str | Path, revision: str | None = None) -> CheckpointFacts:
    """The one reader of a psg_world_model checkpoint's facts. Cached per folder and file version, so a consumer
    that asks several times (config validation, the policy's checks, the weights) opens it once."""
    ckpt = resolve_checkpoint_dir(path_or_repo, revision)
    stamp = tuple((ckpt / f).stat().st_mtime_ns if (ckpt / f).is_file() else 0
                  for f in (*CHECKPOINT_FILES, TRAIN_CONFIG_FILE))
    try:
        return _read_checkpoint_dir(str(ckpt.resolve()), stamp)
    except NotAWorldModelError as e:
        raise ValueError(f"{path_or_repo} {e}") from None


class NotAWorldModelError(ValueError):
    pass


@functools.lru_cache(maxsize=32)
def _read_checkpoint_dir(ckpt: str, stamp: tuple) -> CheckpointFacts:
    ckpt = Path(ckpt)
    raw = json.loads((ckpt / "config.json").read_text())
    if raw.get("type") != "psg_world_model":
        raise NotAWorldModelError(
            f"is a {raw.get('type')!r} checkpoint, not a psg_world_model one. Pass the "
            "pretrained_model folder (or Hub repo) written by `lerobot-train --policy.type=psg_world_model`.")
    config = PSGWorldModelConfig.from_pretrained(ckpt)
    config.device = "cpu"
    train_file = ckpt / TRAIN_CONFIG_FILE
    dataset = json.loads(train_file.read_text()).get("dataset") if train_file.is_file() else None
    return CheckpointFacts(path=ckpt, config=config, training_dataset=dataset)


def load_config(path_or_repo: str | Path, revision: str | None = None) -> tuple[PSGWorldModelConfig, Path]:
    facts = read_checkpoint(path_or_repo, revision)
    return copy.deepcopy(facts.config), facts.path


def load_world_model(path_or_repo: str | Path, device: str | torch.device = "cpu",
                     revision: str | None = None) -> WorldModel:
    """The full world model (encoder, action encoder, predictor, grounding heads), in eval mode."""
    config, ckpt = load_config(path_or_repo, revision)
    model = WorldModel(config.to_world_model_config())
    state = load_file(ckpt / "model.safetensors")
    prefix = "model."
    state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"checkpoint {ckpt} does not match its own config: missing {missing[:5]}, unexpected "
                         f"{unexpected[:5]}")
    return model.to(device).eval()


def load_encoder(path_or_repo: str | Path, device: str | torch.device = "cpu",
                 revision: str | None = None) -> ImageEncoder:
    """Only the deployed part: ViT + projector with its saved image preprocessing (the predictor and the grounding
    heads are neither built nor read)."""
    config, ckpt = load_config(path_or_repo, revision)
    encoder = ImageEncoder(config.to_world_model_config())
    prefix = "model.encoder."
    with safe_open(ckpt / "model.safetensors", framework="pt") as f:
        state = {k[len(prefix):]: f.get_tensor(k) for k in f.keys() if k.startswith(prefix)}
    missing, unexpected = encoder.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"checkpoint {ckpt} does not match its own config: missing {missing[:5]}, unexpected "
                         f"{unexpected[:5]}")
    return encoder.to(device).eval()
