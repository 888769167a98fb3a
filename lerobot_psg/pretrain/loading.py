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

from lerobot_psg.errors import CheckpointError, CheckpointNotFoundError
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
        raise CheckpointNotFoundError(
            f"{p} holds no {' + '.join(CHECKPOINT_FILES)} (looked in ., pretrained_model/ and "
            "checkpoints/last/pretrained_model/)")
    if p.exists() or str(path_or_repo).startswith((".", "/", "~")) or str(path_or_repo).count("/") != 1:
        raise hub_not_reachable(str(path_or_repo), FileNotFoundError(path_or_repo))
    try:
        folder = Path(snapshot_download(str(path_or_repo), revision=revision, allow_patterns=list(CHECKPOINT_FILES)))
    except Exception as e:  # offline and not cached, unknown or private repo, no network
        raise hub_not_reachable(str(path_or_repo), e) from None
    missing = [f for f in CHECKPOINT_FILES if not (folder / f).is_file()]
    if missing:
        raise CheckpointNotFoundError(f"the Hub repo {path_or_repo} has no {' + '.join(missing)}: it is not a "
                                      "checkpoint written by lerobot-train")
    return folder


def hub_not_reachable(repo_id: str, error: Exception) -> CheckpointNotFoundError:
    """What to tell the user when a Hub repo id cannot be resolved: the reason in words, and the fix."""
    from huggingface_hub import constants
    from huggingface_hub.errors import LocalEntryNotFoundError, OfflineModeIsEnabled, RepositoryNotFoundError

    if Path(repo_id).expanduser().exists() or repo_id.startswith((".", "/", "~")) or repo_id.count("/") != 1:
        return CheckpointNotFoundError(f"{repo_id} is neither a checkpoint folder nor a Hub repo id (org/name)")
    if constants.HF_HUB_OFFLINE or isinstance(error, (LocalEntryNotFoundError, OfflineModeIsEnabled)):
        return CheckpointNotFoundError(
            f"the Hub repo {repo_id} is not in the local HF cache ({constants.HF_HUB_CACHE}) and downloading is off "
            "(HF_HUB_OFFLINE=1 or no network). Download it once where there is network (`hf download "
            f"{repo_id}`), run with HF_HUB_OFFLINE=0, or pass the local checkpoint folder instead.")
    if isinstance(error, RepositoryNotFoundError):
        return CheckpointNotFoundError(f"the Hub repo {repo_id} does not exist or is private (log in with `hf auth "
                                       "login` for a private one); check the id, or pass a local checkpoint folder.")
    return CheckpointNotFoundError(f"cannot download the Hub repo {repo_id}: {type(error).__name__}: {error}")


def read_checkpoint(path_or_repo: str | Path, revision: str | None = None) -> CheckpointFacts:
    """The one reader of a psg_world_model checkpoint's facts. Cached per folder and file version, so a consumer
    that asks several times (config validation, the policy's checks, the weights) opens it once."""
    ckpt = resolve_checkpoint_dir(path_or_repo, revision)
    stamp = tuple((ckpt / f).stat().st_mtime_ns if (ckpt / f).is_file() else 0
                  for f in (*CHECKPOINT_FILES, TRAIN_CONFIG_FILE))
    try:
        return _read_checkpoint_dir(str(ckpt.resolve()), stamp)
    except NotAWorldModelError as e:
        raise CheckpointError(f"{path_or_repo} {e}") from None


class NotAWorldModelError(ValueError):
    pass


@functools.lru_cache(maxsize=32)
def _read_checkpoint_dir(ckpt: str, stamp: tuple) -> CheckpointFacts:
    ckpt = Path(ckpt)
    try:
        raw = json.loads((ckpt / "config.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{ckpt / 'config.json'} is not valid JSON ({e}): the file is truncated or corrupted. "
                              f"{_TAKE_ANOTHER}") from None
    if raw.get("type") != "psg_world_model":
        hint = ""
        if raw.get("type") == "psg_jepa" and raw.get("encoder_path"):
            hint = f" This psg_jepa policy's encoder was pretrained as {raw['encoder_path']}."
        raise NotAWorldModelError(
            f"is a {raw.get('type')!r} checkpoint, not a psg_world_model one. Pass the "
            f"pretrained_model folder (or Hub repo) written by `lerobot-train --policy.type=psg_world_model`.{hint}")
    try:
        config = PSGWorldModelConfig.from_pretrained(ckpt)
    except Exception as e:  # e.g. a variant or model_size this version does not know, a field it lacks
        raise CheckpointError(
            f"{ckpt / 'config.json'} cannot be read as a psg_world_model config: {type(e).__name__}: {e}. Was it "
            "written by another version of lerobot_psg? Install that version, or retrain.") from None
    config.device = "cpu"
    train_file = ckpt / TRAIN_CONFIG_FILE
    dataset = json.loads(train_file.read_text()).get("dataset") if train_file.is_file() else None
    return CheckpointFacts(path=ckpt, config=config, training_dataset=dataset)


_TAKE_ANOTHER = ("Take another checkpoint (e.g. an earlier checkpoints/<step>/pretrained_model) or copy or download "
                 "it again.")


def read_weights(model_file: str | Path, prefix: str = "") -> dict[str, torch.Tensor]:
    """The tensors of a model.safetensors whose names start with `prefix` (stripped). A missing, truncated or
    corrupted file is a CheckpointError naming the file, not safetensors' "Error while deserializing header"."""
    model_file = Path(model_file)
    if not model_file.is_file():
        raise CheckpointNotFoundError(f"{model_file} does not exist: the checkpoint is incomplete (a save that was "
                                      f"interrupted?). {_TAKE_ANOTHER}")
    try:
        with safe_open(model_file, framework="pt") as f:
            return {k[len(prefix):]: f.get_tensor(k) for k in f.keys() if k.startswith(prefix)}
    except Exception as e:  # SafetensorError (bad header, short file), OSError
        raise unreadable_weights(model_file, e) from None


def unreadable_weights(model_file: str | Path, error: Exception) -> CheckpointError:
    return CheckpointError(f"{model_file} cannot be read ({type(error).__name__}: {error}): the file is truncated or "
                           f"corrupted, e.g. by an interrupted save or download. {_TAKE_ANOTHER}")


def load_checked(module: torch.nn.Module, state: dict[str, torch.Tensor], source: str | Path,
                 what: str = "its own config.json") -> None:
    """`module.load_state_dict(state)`, refusing weights that do not fit: tensors of another shape (a checkpoint of
    another size than the config says), and missing or unexpected names (another architecture or variant)."""
    own = module.state_dict()
    wrong = [k for k, v in state.items() if k in own and v.shape != own[k].shape]
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    if wrong or missing or unexpected:
        parts = []
        if wrong:
            k = wrong[0]
            parts.append(f"{len(wrong)} tensor(s) of another shape, e.g. {k} {tuple(state[k].shape)} in the file but "
                         f"{tuple(own[k].shape)} by the config")
        if missing:
            parts.append(f"missing {missing[:5]}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}")
        raise CheckpointError(
            f"{source} does not fit {what}: {'; '.join(parts)}. The weights and the config come from "
            "different models (another model_size, geometry or variant): keep config.json and model.safetensors of "
            "one checkpoint together.")
    module.load_state_dict(state, strict=True)


def load_config(path_or_repo: str | Path, revision: str | None = None) -> tuple[PSGWorldModelConfig, Path]:
    facts = read_checkpoint(path_or_repo, revision)
    return copy.deepcopy(facts.config), facts.path


def load_world_model(path_or_repo: str | Path, device: str | torch.device = "cpu",
                     revision: str | None = None) -> WorldModel:
    """The full world model (encoder, action encoder, predictor, grounding heads), in eval mode."""
    config, ckpt = load_config(path_or_repo, revision)
    model = WorldModel(config.to_world_model_config())
    load_checked(model, read_weights(ckpt / "model.safetensors", prefix="model."), ckpt / "model.safetensors")
    return model.to(device).eval()


def load_encoder(path_or_repo: str | Path, device: str | torch.device = "cpu",
                 revision: str | None = None) -> ImageEncoder:
    """Only the deployed part: ViT + projector with its saved image preprocessing (the predictor and the grounding
    heads are neither built nor read)."""
    config, ckpt = load_config(path_or_repo, revision)
    encoder = ImageEncoder(config.to_world_model_config())
    load_checked(encoder, read_weights(ckpt / "model.safetensors", prefix="model.encoder."),
                 ckpt / "model.safetensors")
    return encoder.to(device).eval()
