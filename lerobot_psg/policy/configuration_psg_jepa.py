"""LeRobot config of the PSG-JEPA policy: `lerobot-train --policy.type=psg_jepa`.

Every LeRobot CLI imports this module at start-up (plugin discovery), so it imports nothing heavy: the encoder
checkpoint is only opened when `frame_gap` has to be read from it, and then lazily.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, fields
from pathlib import Path

import draccus
from huggingface_hub.constants import CONFIG_NAME
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from lerobot_psg import dataset_windows, resume_data_order
from lerobot_psg.errors import PSGConfigError
from lerobot_psg.policy.encoded_format import ENCODED_PREFIX, camera_key
from lerobot_psg.policy.readout import READOUTS, Readout, make_readout
from lerobot_psg.presets import adamw_preset, cosine_warmup_preset, encoder_normalization_mapping
from lerobot_psg.world_model.config import (ENCODER_GEOMETRY_FIELDS, IMAGENET_MEAN, IMAGENET_STD, SIZE_PRESETS,
                                            WorldModelConfig)

logger = logging.getLogger(__name__)
VISUAL_READOUTS = tuple(READOUTS)  # --policy.readout.type's choices (lerobot_psg/policy/readout.py)
ENV_STATES = ("none", "input", "estimate", "estimate+visual")  # --policy.env_state's choices
# The deprecated flags that env_state replaces, and the value each stands for when it is given as true (false: not
# that value).
ENV_STATE_ALIASES = {"use_env_state": lambda v: v == "input",
                     "estimate_env_state": lambda v: v.startswith("estimate"),
                     "head_reads_visual": lambda v: v != "estimate"}
DEFAULT_FRAME_GAP = 5  # the world model's default frameskip, used when there is no checkpoint to read it from


@dataclass
class EncoderSpec:
    """The encoder's geometry and input normalization: filled, not set. With `encoder_path` it is read from the
    checkpoint when the policy is built, and saved in the policy's config.json, so that a reloaded policy rebuilds
    its encoder without opening the encoder checkpoint again; without it it comes from `model_size`'s preset. A
    value given that differs from the checkpoint's is refused."""

    image_size: int | None = None
    patch_size: int | None = None
    embed_dim: int | None = None  # also the latent size fed to the head
    encoder_depth: int | None = None
    encoder_heads: int | None = None
    projector_hidden: int | None = None
    image_mean: list[float] | None = None
    image_std: list[float] | None = None
    camera: str | None = None  # the camera the encoder was pretrained on (read from the checkpoint)

    def fill_from_preset(self, model_size: str) -> None:
        for name in ENCODER_GEOMETRY_FIELDS:
            if getattr(self, name) is None:
                setattr(self, name, SIZE_PRESETS[model_size][name])
        self.image_mean = list(IMAGENET_MEAN) if self.image_mean is None else self.image_mean
        self.image_std = list(IMAGENET_STD) if self.image_std is None else self.image_std

    def read_from(self, wm: WorldModelConfig, camera: str, source: str) -> None:
        """Take an encoder checkpoint's geometry (its world model config `wm`), refusing one given otherwise."""
        for name in ENCODER_GEOMETRY_FIELDS:
            value, expected = getattr(self, name), getattr(wm, name)
            if value is not None and value != expected:
                what = " (the latent size the head is built for)" if name == "embed_dim" else ""
                raise ValueError(
                    f"--policy.encoder.{name}={value}{what} does not match the {source}, which has {name}={expected}. "
                    f"Drop --policy.encoder.{name} (the encoder geometry is read from the checkpoint) or pass an "
                    "encoder checkpoint of that size.")
            setattr(self, name, expected)
        self.image_mean, self.image_std, self.camera = list(wm.image_mean), list(wm.image_std), camera

    def world_model_config(self, in_channels: int) -> WorldModelConfig:
        """What `ImageEncoder` is built from."""
        return WorldModelConfig(**{name: getattr(self, name) for name in ENCODER_GEOMETRY_FIELDS},
                                in_channels=in_channels, image_mean=tuple(self.image_mean),
                                image_std=tuple(self.image_std))


@dataclass
class ReadoutSpec:
    """What the head reads of the encoder per frame (`--policy.readout.<name>`; lerobot_psg/policy/readout.py).
    `build()` gives the `Readout` that the model encodes and decodes through."""

    type: str = "cls"  # cls, patches or cls_pixels (VISUAL_READOUTS)
    queries: int = 16  # "patches": learned attention queries over the patch tokens
    value_dim: int = 64  # "patches": values per query
    thumbnail_size: int = 32  # "cls_pixels": the thumbnail's side in pixels

    def build(self) -> Readout:
        """The readout `type` with the settings it takes (the others are ignored); an unknown type, or a setting it
        cannot take, raises PSGConfigError."""
        return make_readout(self.type, self.thumbnail_size, self.queries, self.value_dim,
                            flag="--policy.readout.type")


@dataclass
class HeadSpec:
    """The action head's architecture (`--policy.head.<name>`): OpenVLA-OFT's L1 regression head, a residual MLP that
    gives a whole chunk in one forward pass, and the projectors of the vector inputs it reads."""

    hidden_dim: int = 1024
    num_blocks: int = 4
    dropout: float = 0.0
    proprio_hidden_dim: int = 256  # output size of the robot state's projector (and of the env state's)
    # z-score each visual feature by its running moments in training (RunningStandardizer): a trained latent and a
    # thumbnail's pixels then reach the head at one scale (benchmarks/head_input_scale.py measures the two)
    normalize_visual: bool = False


@dataclass
class TaskSpec:
    """Conditioning on the task string (`--policy.task.<name>`), for multi-task datasets."""

    condition: bool = False  # read the task through a learned embedding
    names: list[str] | None = None  # the known tasks: filled from the dataset's task list when condition
    embed_dim: int = 64


class _FlatEncoderKey:
    """config.json files written before `encoder` was one nested spec hold its values as flat keys (`embed_dim`, ...,
    `encoder_camera`). Each is a field that the CLI does not offer (init=False) and that reads None: draccus sets it
    when it loads such a file, and the value goes into `encoder`."""

    def __init__(self, spec_name: str):
        self.spec_name = spec_name

    def __get__(self, obj, owner=None):
        return None

    def __set__(self, obj, value) -> None:
        if value is not None:
            setattr(obj.encoder, self.spec_name, value)


def _flat_encoder_key(spec_name: str):
    return field(default=_FlatEncoderKey(spec_name), init=False, repr=False, compare=False)


# The flat fields that `readout`, `head` and `task` replace: deprecated name -> (group, name in the group's spec).
DEPRECATED_FLAT_KEYS = {
    "visual_readout": ("readout", "type"), "readout_queries": ("readout", "queries"),
    "readout_value_dim": ("readout", "value_dim"), "thumbnail_size": ("readout", "thumbnail_size"),
    "head_hidden_dim": ("head", "hidden_dim"), "head_num_blocks": ("head", "num_blocks"),
    "head_dropout": ("head", "dropout"), "proprio_hidden_dim": ("head", "proprio_hidden_dim"),
    "condition_on_task": ("task", "condition"), "task_names": ("task", "names"),
    "task_embed_dim": ("task", "embed_dim"),
}


class _DeprecatedFlatKey:
    """A deprecated flat field (DEPRECATED_FLAT_KEYS) that `readout`, `head` or `task` replaced. Unlike
    _FlatEncoderKey it is an init field, so the old spelling still works as a flag (`--policy.head_hidden_dim=64`),
    a keyword argument, and a key of config.json files written before (all set it in __init__, before validation).
    It always reads None, so a config saves its value once, in the nested spec. A value given goes into the spec,
    unless the spec already holds another value than its default (the new spelling, e.g. a flag given on top of an
    older checkpoint's config.json): that one is kept. __post_init__ logs what was read."""

    def __set_name__(self, owner, name: str) -> None:
        self.flat_name = name
        self.group, self.spec_name = DEPRECATED_FLAT_KEYS[name]

    def __get__(self, obj, owner=None):
        return None

    def __set__(self, obj, value) -> None:
        if value is None:
            return
        spec = getattr(obj, self.group)
        current, default = getattr(spec, self.spec_name), getattr(type(spec)(), self.spec_name)
        new = f"--policy.{self.group}.{self.spec_name}"
        kept = current != default and current != value
        if not kept:
            setattr(spec, self.spec_name, value)
        note = (f"{self.flat_name}={_as_flag(value)} ignored ({new}={_as_flag(current)} is given)" if kept
                else self.flat_name)
        if obj.__dict__.get("_initialized"):
            _warn_deprecated_flat_keys([note])
        else:  # in __init__: __post_init__ logs them together
            obj.__dict__.setdefault("_deprecated_read", []).append(note)


def _as_flag(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return f"[{','.join(map(str, value))}]" if isinstance(value, list) else str(value)


def _warn_deprecated_flat_keys(notes: list[str]) -> None:
    """One short line, also for an older checkpoint's config.json that spells all eleven the old way: the names read
    (their values went into the nested specs), and in full only the values ignored for a new spelling given too."""
    read = [n for n in notes if n in DEPRECATED_FLAT_KEYS]
    ignored = [n for n in notes if n not in DEPRECATED_FLAT_KEYS]
    parts = [f"read {', '.join(read)} into --policy.readout.*/head.*/task.*"] if read else []
    logger.warning("deprecated psg_jepa settings (flags, or an older config.json): %s; save the config again to "
                   "write the new spellings", "; ".join(parts + ignored))


def _env_state_of(use_env_state: bool = False, estimate_env_state: bool = False, head_reads_visual: bool = True) -> str:
    """env_state's value for its deprecated flags, with their former defaults."""
    if estimate_env_state and use_env_state:
        raise PSGConfigError("--policy.estimate_env_state=true feeds the head an estimate of the env state in place of "
                             "the observed one: drop --policy.use_env_state=true (or the estimate). Both are "
                             "deprecated: --policy.env_state=input or --policy.env_state=estimate says it in one")
    if not head_reads_visual and not estimate_env_state:
        raise PSGConfigError("--policy.head_reads_visual=false leaves the cameras unread unless the env state is "
                             "estimated from them: add --policy.estimate_env_state=true, or keep head_reads_visual=true "
                             "(both deprecated: --policy.env_state=estimate says it in one)")
    if use_env_state:
        return "input"
    if estimate_env_state:
        return "estimate+visual" if head_reads_visual else "estimate"
    return "none"


def fold_env_state(env_state: str, given: dict[str, bool]) -> str:
    """env_state's value from it and the deprecated flags `given` (those set, by name, as ENV_STATE_ALIASES): an
    env_state other than "none" must agree with each, else they decide it (_env_state_of). An unknown env_state, or
    flags that contradict each other or it, raise PSGConfigError."""
    if env_state not in ENV_STATES:
        raise PSGConfigError(f"unknown env_state {env_state!r}; choose one of {', '.join(ENV_STATES)}")
    if not given:
        return env_state
    if env_state != "none":  # both spellings: they must agree
        for name, value in given.items():
            if ENV_STATE_ALIASES[name](env_state) != value:
                raise PSGConfigError(f"--policy.{name}={str(value).lower()} (deprecated) contradicts "
                                     f"--policy.env_state={env_state}: drop --policy.{name}")
        return env_state
    return _env_state_of(**given)


@PreTrainedConfig.register_subclass("psg_jepa")
@dataclass
class PSGJEPAConfig(PreTrainedConfig):
    """PSG-JEPA policy: the (grounded) JEPA image encoder + an OFT-style MLP head that regresses a whole chunk of
    continuous actions in one forward pass, trained with L1.

    Inputs per query: two frames of every camera (the current one and the one `frame_gap` steps earlier), each
    through the shared encoder; optionally `observation.state` through a small projector and the task string
    through an embedding (multi-task datasets).

    Args:
        encoder_path: the `pretrained_model/` folder (or lerobot-train output dir, or Hub repo id) written by
            `lerobot-train --policy.type=psg_world_model`. Any variant works (psg, lewm, action_idm, ...). None:
            a freshly initialized encoder of preset `model_size`.
        model_size: encoder preset (lewm, small, cpu, tiny) when `encoder_path` is None.
        encoder: the encoder's geometry and normalization (`EncoderSpec`), filled from the `encoder_path`
            checkpoint or the `model_size` preset; not a setting.
        freeze_encoder: keep the encoder fixed (weights and BatchNorm statistics); otherwise it is fine-tuned
            jointly with the head at `encoder_lr`.
        random_shift: training only, on camera frames (the fine-tuning path): DrQ's random-shift augmentation, each
            sample's frames padded by this many pixels and cropped back at a random offset (0: off). An encoded
            dataset holds the encoder's outputs, not frames, so it takes no augmentation.
        encoder_lr: learning rate of the encoder's parameter group. None: `optimizer_lr / 10` for a pretrained
            encoder, `optimizer_lr` for a fresh one.
        frame_gap: env steps between the two frames of a camera. None: the loaded world model's frameskip (the
            step its latents were trained to predict across), or 5 without a checkpoint.
        camera_keys: cameras fed to the encoder. None: every camera of the dataset; []: none (a policy on state
            only, e.g. the true-state ceiling with env_state=input).
        readout: what of the encoder the head reads per frame (`ReadoutSpec`, lerobot_psg/policy/readout.py).
            `readout.type`: "cls", the world model's latent z (the projected CLS token); "patches", z plus a spatial
            attention readout of the ViT's patch tokens (`readout.queries` learned queries of `readout.value_dim`
            values, each also giving the image position it attends to); "cls_pixels", z plus the frame itself
            area-averaged to `readout.thumbnail_size` x `readout.thumbnail_size` (normalized like the encoder's
            input). `readout.build()` gives the `Readout` object.
        match_training_frame_size: a camera frame of another size than the training frames (the camera's
            input_features shape), e.g. LeRobot's stock aloha env's 480x640 where the demos were 72x96, is first
            area-averaged (or, larger, bilinearly resized) to the training size, so that it reaches the encoder and
            the thumbnail through the same resize as the training frames did. With it, a policy trained on 72x96
            stock-shaded frames places the cube on stock first frames to 2.3 cm instead of 3.6 (docs/results.md
            section 12).
        env_state: what the head reads of `observation.environment_state` (object poses; LeRobot's key).
            "none": nothing; the head reads the visual features [+ the robot state].
            "input": the observed env state too, through its own projector. The env must report it at eval
            (aloha_fast: --env.include_env_state=true).
            "estimate": an MLP estimates the env state from the visual features (trained on the dataset's recorded
            object poses with an MSE of weight `env_state_loss_weight`), and the head reads the robot state and that
            estimate only (a state bottleneck: what the head learns from 50 demos is a function of a few numbers,
            not of a 128-d latent per frame). The env state is a training label only: at eval the policy needs the
            cameras (and the robot state), never the object poses. In training the head reads the recorded pose
            (teacher forcing: it learns what a policy on the true state learns), at eval the estimate. Why: on ALOHA
            transfer cube a head on the true cube pose succeeds, one on the frozen latent does not, and the latent
            does place the cube (docs/results.md section 10).
            "estimate+visual": the same estimate, and the head reads the visual features as well.
        use_env_state, estimate_env_state, head_reads_visual: deprecated spellings of env_state, still read from
            flags and from config.json files written before it (None: not given). use_env_state=true is
            env_state=input; estimate_env_state=true is "estimate+visual", or "estimate" with
            head_reads_visual=false. One that contradicts another, or a given env_state, is refused.
        allow_encoder_camera_mismatch: use an encoder pretrained on a camera that this policy does not see.
        use_proprio: read `observation.state` (through a projector of `head.proprio_hidden_dim` outputs).
        task: conditioning on the task string (`TaskSpec`): `task.condition` reads it through a learned embedding of
            `task.embed_dim`; `task.names`, the known tasks, is filled from the dataset's task list.
        chunk_size / n_action_steps: actions predicted per query / executed open-loop before the next query.
        head: the action head's architecture (`HeadSpec`): `head.hidden_dim`, `head.num_blocks` residual blocks,
            `head.dropout`, and `head.proprio_hidden_dim`, the output size of the robot state's (and the env
            state's) projector.
        temporal_ensemble_coeff: ACT's temporal ensembling (None: off). A chunk is predicted at every step and
            each executed action is the exp(-coeff * i)-weighted mean of every prediction made for that step
            (i = 0 the oldest; ACT uses 0.01). Needs n_action_steps=1.
        preload_encoded: training on a `lerobot-psg-encode` dataset, load its encoder outputs, state and actions
            into memory once and build every training window (earlier frame, action chunk, padding) from them by
            frame index. The dataset then returns one row per sample instead of LeRobot's per-key window queries
            (about 7 ms per key and sample: a step at batch 64 took about a second). Same batches, same loss.
        visual_readout, readout_queries, readout_value_dim, thumbnail_size; head_hidden_dim, head_num_blocks,
        head_dropout, proprio_hidden_dim; condition_on_task, task_names, task_embed_dim: deprecated flat spellings of
            `readout.type`, `readout.queries`, ...; `head.hidden_dim`, ...; `task.condition`, `task.names`,
            `task.embed_dim` (DEPRECATED_FLAT_KEYS), still read from flags and from config.json files written
            before (a value given in the nested spec, other than its default, wins). They always read None.
    """

    # Encoder
    encoder_path: str | None = None
    encoder_revision: str | None = None
    model_size: str = "cpu"
    encoder: EncoderSpec = field(default_factory=EncoderSpec)  # filled from the checkpoint or the preset
    freeze_encoder: bool = False
    encoder_lr: float | None = None
    random_shift: int = 0
    allow_encoder_camera_mismatch: bool = False

    # Inputs
    camera_keys: list[str] | None = None
    frame_gap: int | None = None
    use_proprio: bool = True
    env_state: str = "none"
    env_state_loss_weight: float = 1.0
    readout: ReadoutSpec = field(default_factory=ReadoutSpec)
    match_training_frame_size: bool = True
    task: TaskSpec = field(default_factory=TaskSpec)

    # Head (OpenVLA-OFT's L1 regression head: residual MLP, one forward pass per chunk)
    chunk_size: int = 8
    n_action_steps: int = 8
    head: HeadSpec = field(default_factory=HeadSpec)
    temporal_ensemble_coeff: float | None = None

    # Training data
    preload_encoded: bool = False

    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=encoder_normalization_mapping)

    # Optimizer / scheduler presets (AdamW, warmup then cosine; LeRobot shrinks the schedule to --steps).
    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 500
    scheduler_decay_steps: int = 100_000

    push_to_hub: bool = False  # an offline run must never fail on the upload

    # Deprecated: env_state's former flags (see the docstring); folded into env_state, then None.
    use_env_state: bool | None = None
    estimate_env_state: bool | None = None
    head_reads_visual: bool | None = None

    # Deprecated: the flat fields that readout, head and task replace (see _DeprecatedFlatKey); they read None.
    # After every other field, so that __init__ has set the nested specs when it sets these.
    visual_readout: str | None = _DeprecatedFlatKey()
    readout_queries: int | None = _DeprecatedFlatKey()
    readout_value_dim: int | None = _DeprecatedFlatKey()
    thumbnail_size: int | None = _DeprecatedFlatKey()
    head_hidden_dim: int | None = _DeprecatedFlatKey()
    head_num_blocks: int | None = _DeprecatedFlatKey()
    head_dropout: float | None = _DeprecatedFlatKey()
    proprio_hidden_dim: int | None = _DeprecatedFlatKey()
    condition_on_task: bool | None = _DeprecatedFlatKey()
    task_names: list[str] | None = _DeprecatedFlatKey()
    task_embed_dim: int | None = _DeprecatedFlatKey()

    # Not settings: the flat keys of older config.json files, read into `encoder` (see _FlatEncoderKey).
    image_size: int | None = _flat_encoder_key("image_size")
    patch_size: int | None = _flat_encoder_key("patch_size")
    embed_dim: int | None = _flat_encoder_key("embed_dim")
    encoder_depth: int | None = _flat_encoder_key("encoder_depth")
    encoder_heads: int | None = _flat_encoder_key("encoder_heads")
    projector_hidden: int | None = _flat_encoder_key("projector_hidden")
    image_mean: list[float] | None = _flat_encoder_key("image_mean")
    image_std: list[float] | None = _flat_encoder_key("image_std")
    encoder_camera: str | None = _flat_encoder_key("camera")

    def __post_init__(self):
        super().__post_init__()
        self._fold_env_state_aliases()
        if self.__dict__.get("_deprecated_read"):
            _warn_deprecated_flat_keys(self.__dict__.pop("_deprecated_read"))
        self.__dict__["_initialized"] = True  # a deprecated flat key set from now on logs at once
        dataset_windows.install()  # windows for the cameras and the action only (see windowed_keys)
        resume_data_order.install()  # exact data order after a resume past the first epoch
        if self.encoder_path is None:
            if self.model_size not in SIZE_PRESETS:
                raise PSGConfigError(
                    f"Unknown model_size {self.model_size!r}. Choose one of: {', '.join(SIZE_PRESETS)}")
            self.encoder.fill_from_preset(self.model_size)
        if self.frame_gap is None:
            # Needed before the policy exists: lerobot-train builds the dataset (and its delta timestamps) first.
            self.frame_gap = self._encoder_frameskip() if self.encoder_path else DEFAULT_FRAME_GAP
        if self.frame_gap < 1:
            raise PSGConfigError(f"frame_gap must be >= 1, got {self.frame_gap}")
        if self.chunk_size < 1:
            raise PSGConfigError(f"chunk_size must be >= 1, got {self.chunk_size}")
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise PSGConfigError(
                f"n_action_steps ({self.n_action_steps}) must be between 1 and chunk_size ({self.chunk_size}): the "
                "policy executes at most one predicted chunk per query.")
        self.readout.build()  # refuses an unknown readout.type, or settings it cannot take
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise PSGConfigError(
                f"temporal ensembling predicts a chunk at every step, so it needs --policy.n_action_steps=1 (got "
                f"{self.n_action_steps}); or drop --policy.temporal_ensemble_coeff to execute chunks open-loop.")
        if self.random_shift < 0:
            raise PSGConfigError(f"random_shift is a number of pixels >= 0, got {self.random_shift}")
        if self.preload_encoded and not self.freeze_encoder:
            raise PSGConfigError("--policy.preload_encoded=true trains on a frozen encoder's stored outputs: add "
                                 "--policy.freeze_encoder=true (to fine-tune the encoder, train on the image dataset)")
        if self.env_state_loss_weight <= 0:
            raise PSGConfigError(f"env_state_loss_weight must be > 0, got {self.env_state_loss_weight}")
        if self.n_obs_steps != 1:
            raise PSGConfigError("psg_jepa sets its observation window with frame_gap; leave n_obs_steps at 1")

    def _fold_env_state_aliases(self) -> None:
        """`use_env_state`, `estimate_env_state` and `head_reads_visual` (deprecated) -> `env_state`."""
        given = {name: getattr(self, name) for name in ENV_STATE_ALIASES if getattr(self, name) is not None}
        for name in ENV_STATE_ALIASES:
            setattr(self, name, None)
        self.env_state = fold_env_state(self.env_state, given)
        if not given:
            return
        logger.warning("--policy.%s: deprecated, --policy.env_state=%s says the same", "/".join(given),
                       self.env_state)

    def _save_pretrained(self, save_directory: Path) -> None:
        # LeRobot's, without the flat encoder keys and the deprecated flat keys (they read None: the values are in
        # `encoder`, `readout`, `head` and `task`).
        encoded = draccus.encode(self, PreTrainedConfig)
        for f in fields(self):
            if isinstance(f.default, _FlatEncoderKey) or f.name in DEPRECATED_FLAT_KEYS:
                encoded.pop(f.name)
        with open(save_directory / CONFIG_NAME, "w") as f:
            json.dump(encoded, f, indent=4)

    def _encoder_frameskip(self) -> int:
        from lerobot_psg.errors import CheckpointNotFoundError
        from lerobot_psg.pretrain.loading import load_config  # lazy: keeps CLI start-up light

        try:
            wm_config, _ = load_config(self.encoder_path, self.encoder_revision)
        except CheckpointNotFoundError as e:  # no such folder, or a Hub repo not in the cache: says why and the fix
            raise PSGConfigError(
                f"cannot open --policy.encoder_path={self.encoder_path}: {e} --policy.encoder_path takes the "
                "pretrained_model folder (or output dir) written by `lerobot-train --policy.type=psg_world_model`, "
                "or a Hub repo id of one.") from e
        except ValueError as e:  # a checkpoint of another type: the message says what to pass instead
            raise PSGConfigError(f"--policy.encoder_path={self.encoder_path}: {e}") from e
        except Exception as e:  # missing folder, uncached or unknown Hub repo, no network
            raise PSGConfigError(
                f"cannot open --policy.encoder_path={self.encoder_path}: {type(e).__name__}: {e}. Pass the "
                "pretrained_model folder (or output dir) written by `lerobot-train --policy.type=psg_world_model`, "
                "or a Hub repo id of one (with HF_HUB_OFFLINE=1 it must already be in the HF cache).") from e
        return int(wm_config.frameskip)

    # --- what LeRobot asks of a policy config -------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list[int] | None:
        # The earlier frame and the current one; LeRobot loads both for every observation.* key. Preloaded encoded
        # data builds its windows itself (lerobot_psg/policy/preloaded.py): one row per sample.
        return None if self.preload_encoded else [-self.frame_gap, 0]

    @property
    def action_delta_indices(self) -> list[int] | None:
        return None if self.preload_encoded else list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def windowed_keys(self, ds_meta) -> set[str] | None:
        """What the policy reads as windows: (earlier, current) frames of its cameras (images, or their encoder
        outputs in a lerobot-psg-encode dataset, which keep the camera keys) and the action chunk. State and env
        state are read at the current step only, so LeRobot does not window them (lerobot_psg/dataset_windows.py)."""
        def camera_of(key: str) -> str | None:
            if key.startswith(ENCODED_PREFIX):
                return camera_key(key)
            return key if key.startswith(OBS_IMAGES + ".") else None

        used = set(self.camera_keys) if self.camera_keys is not None else None
        cameras = {k for k in ds_meta.features if camera_of(k) and (used is None or camera_of(k) in used)}
        return {*cameras, ACTION}

    def get_optimizer_preset(self) -> AdamWConfig:
        return adamw_preset(self)

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return cosine_warmup_preset(self)

    @property
    def resolved_encoder_lr(self) -> float:
        if self.encoder_lr is not None:
            return self.encoder_lr
        return self.optimizer_lr / 10 if self.encoder_path else self.optimizer_lr

    @property
    def cameras(self) -> list[str]:
        return list(self.camera_keys) if self.camera_keys is not None else list(self.image_features)

    @property
    def uses_proprio(self) -> bool:
        return self.use_proprio and self.robot_state_feature is not None

    @property
    def uses_env_state(self) -> bool:
        """The head reads the observed env state (at train and eval time)."""
        return self.env_state == "input" and self.env_state_feature is not None

    @property
    def estimates_env_state(self) -> bool:
        """The env state is estimated from the cameras; the observed one is a training label only."""
        return self.env_state.startswith("estimate") and self.env_state_feature is not None

    @property
    def trains_on_env_state(self) -> bool:
        """Training reads the dataset's env state, as an input or as the estimator's label."""
        return self.uses_env_state or self.estimates_env_state

    @property
    def head_reads_visual_features(self) -> bool:
        """The head reads the visual features (all but the env_state=estimate bottleneck)."""
        return self.env_state != "estimate"

    def validate_features(self) -> None:
        available = sorted(k for k, f in self.input_features.items() if f.type is FeatureType.VISUAL)
        if self.env_state == "input" and self.env_state_feature is None:
            raise ValueError(f"--policy.env_state=input needs '{OBS_ENV_STATE}' in the dataset, which has none. "
                             "Record it (lerobot-psg-record writes it for ALOHA), or pass --policy.env_state=none.")
        estimate = self.env_state.startswith("estimate")
        if estimate and self.env_state_feature is None:
            raise ValueError(f"--policy.env_state={self.env_state} learns '{OBS_ENV_STATE}' from the dataset, which "
                             "has none. Record the object poses with the demos (lerobot-psg-record --env_state), or "
                             "pass --policy.env_state=none.")
        if estimate and self.camera_keys is not None and not self.camera_keys:
            raise ValueError(f"--policy.env_state={self.env_state} estimates the env state from the cameras, and "
                             "--policy.camera_keys=[] leaves none: keep a camera")
        if self.head.normalize_visual and self.camera_keys is not None and not self.camera_keys:
            raise ValueError("--policy.head.normalize_visual=true normalizes the cameras' features, and "
                             "--policy.camera_keys=[] leaves none: keep a camera, or drop the flag")
        if self.camera_keys is not None and not self.camera_keys:
            if not (self.uses_proprio or self.uses_env_state):
                raise ValueError("--policy.camera_keys=[] leaves the policy no input: keep a camera, or use "
                                 "observation.state / observation.environment_state (--policy.env_state=input)")
            if self.action_feature is None:
                raise ValueError(f"psg_jepa needs an '{ACTION}' feature in the dataset")
            return
        if not available:
            raise ValueError("psg_jepa needs at least one camera: the dataset has no observation.images.* feature")
        missing = [k for k in self.cameras if k not in available]
        if missing:
            raise ValueError(f"camera(s) {missing} of --policy.camera_keys are not in the dataset. Cameras "
                             f"available: {available}. Pass --policy.camera_keys=[...] with some of those.")
        channels = {k: self.input_features[k].shape[0] for k in self.cameras}
        if len(set(channels.values())) > 1:
            raise ValueError(f"the cameras share one encoder, so they need the same number of channels; got "
                             f"{channels}. Pick cameras of one kind with --policy.camera_keys=[...].")
        if self.use_proprio and self.robot_state_feature is None:
            raise ValueError(f"--policy.use_proprio=true needs '{OBS_STATE}' in the dataset, which has none. "
                             "Record the dataset with observation.state, or pass --policy.use_proprio=false.")
        if self.action_feature is None:
            raise ValueError(f"psg_jepa needs an '{ACTION}' feature in the dataset")

    @property
    def image_channels(self) -> int | None:
        return self.input_features[self.cameras[0]].shape[0] if self.cameras else None
