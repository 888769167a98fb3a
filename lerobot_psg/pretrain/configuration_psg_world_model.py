"""LeRobot config of the world-model pretraining stage: `lerobot-train --policy.type=psg_world_model`."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from lerobot_psg import dataset_windows, resume_data_order
from lerobot_psg.errors import PSGConfigError
from lerobot_psg.recording_meta import read_recording_meta
from lerobot_psg.presets import adamw_preset, cosine_warmup_preset, encoder_normalization_mapping
from lerobot_psg.world_model.config import (GEOMETRY_FIELDS, SIZE_PRESETS, WorldModelConfig, load_variant,
                                            variant_names)
from lerobot_psg.world_model.window import action_offsets, frame_offsets, window_span


def pick_camera(camera_key: str | None, cameras: list[str], recording: dict) -> str | None:
    """The camera the world model trains on: the flag, else the recording's default camera (recording_meta), else
    the dataset's first camera."""
    if camera_key is not None:
        return camera_key
    if recording.get("default_camera") in cameras:
        return recording["default_camera"]
    return cameras[0] if cameras else None


@PreTrainedConfig.register_subclass("psg_world_model")
@dataclass
class PSGWorldModelConfig(PreTrainedConfig):
    """PSG-JEPA world model (LeWM backbone + training-only grounding heads).

    `variant` picks the objective (psg, lewm, action_idm, no_state, no_transition, adjacent, endpoint; see
    configs/variants/); `model_size` picks the geometry (lewm, small, cpu, tiny), and any geometry field set
    explicitly overrides the preset.
    """

    variant: str = "psg"
    model_size: str = "cpu"
    # Geometry; None takes the value of `model_size`'s preset (the saved config.json holds the resolved values).
    image_size: int | None = None
    patch_size: int | None = None
    embed_dim: int | None = None
    encoder_depth: int | None = None
    encoder_heads: int | None = None
    projector_hidden: int | None = None
    predictor_depth: int | None = None
    predictor_heads: int | None = None
    predictor_dim_head: int | None = None
    predictor_mlp_dim: int | None = None
    predictor_dropout: float = 0.1
    image_mean: list[float] = field(default_factory=lambda: [0.485, 0.456, 0.406])
    image_std: list[float] = field(default_factory=lambda: [0.229, 0.224, 0.225])

    # Data layout
    camera_key: str | None = None  # None: the dataset's first camera
    state_keys: list[str] = field(default_factory=lambda: ["observation.state"])
    joint_indices: list[int] | None = None  # entries of observation.state that are joint angles q; None: all
    num_frames: int = 4  # T = C + 1
    frameskip: int = 5  # env steps between model frames; also the action chunk length per model step
    # State and action windows from an in-memory copy of those columns instead of LeRobot's per-key queries (the
    # same tensors, less CPU per sample: lerobot_psg/pretrain/preloaded_windows.py); LeRobot windows the camera.
    # A policy made without its dataset reads the windows its batches bring, as with false.
    preload_state_actions: bool = True

    # Objective
    sigreg_weight: float = 0.09
    grounding_weight: float = 0.1
    sigreg_num_proj: int = 1024
    grounding_hidden: int = 256

    # Optimizer / scheduler presets (LeWM: AdamW 5e-5, wd 1e-3, clip 1.0, warmup then cosine, stepped per step)
    optimizer_lr: float = 5e-5
    optimizer_weight_decay: float = 1e-3
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 1000
    scheduler_decay_steps: int = 100_000

    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=encoder_normalization_mapping)
    push_to_hub: bool = False  # an offline run must never fail on the upload

    def __post_init__(self):
        super().__post_init__()
        dataset_windows.install()  # windows for the keys this stage reads only (see windowed_keys)
        resume_data_order.install()  # exact data order after a resume past the first epoch
        if self.variant not in variant_names():
            raise PSGConfigError(f"Unknown variant {self.variant!r}. Choose one of: {', '.join(variant_names())}")
        if self.model_size not in SIZE_PRESETS:
            raise PSGConfigError(f"Unknown model_size {self.model_size!r}. Choose one of: {', '.join(SIZE_PRESETS)}")
        for name, value in SIZE_PRESETS[self.model_size].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        if self.num_frames < 2:
            raise PSGConfigError(f"num_frames must be >= 2 (context + one target), got {self.num_frames}")
        if self.frameskip < 1:
            raise PSGConfigError(f"frameskip must be >= 1, got {self.frameskip}")
        if self.normalization_mapping.get("STATE") != NormalizationMode.MEAN_STD:
            raise PSGConfigError("psg_world_model needs STATE normalized with MEAN_STD (Delta q statistics are kept in "
                             "those units); remove the override of normalization_mapping['STATE']")
        try:
            self.objective()  # validates the variant's horizons against num_frames
        except ValueError as e:
            raise PSGConfigError(str(e)) from e

    # --- what LeRobot asks of a policy config -------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list[int]:
        return frame_offsets(self.num_frames, self.frameskip)

    @property
    def action_delta_indices(self) -> list[int]:
        return action_offsets(self.num_frames, self.frameskip)

    @property
    def reward_delta_indices(self) -> None:
        return None

    def windowed_keys(self, ds_meta) -> set[str]:
        """What LeRobot windows for the world model (lerobot_psg/dataset_windows.py): its camera, and its state keys
        and the action unless the policy builds their windows itself (preload_state_actions); other keys (probe
        targets, other cameras) stay single frames, unread."""
        camera = pick_camera(self.camera_key, list(ds_meta.camera_keys), read_recording_meta(ds_meta.root))
        return {camera} if self.preload_state_actions else {camera, *self.state_keys, "action"}

    @property
    def drop_n_last_frames(self) -> int:
        # Never sample a window that runs past its episode's end: no padded frame reaches any loss term.
        return window_span(self.num_frames, self.frameskip)

    def get_optimizer_preset(self) -> AdamWConfig:
        return adamw_preset(self)

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return cosine_warmup_preset(self)

    def validate_features(self) -> None:
        cameras = list(self.image_features)
        if not cameras:
            raise ValueError("psg_world_model needs a camera: the dataset has no observation.images.* feature")
        self.camera_key = pick_camera(self.camera_key, cameras, {})
        if self.camera_key not in cameras:
            raise ValueError(f"camera_key {self.camera_key!r} is not in the dataset. Available cameras: "
                             f"{cameras}. Pass --policy.camera_key=<one of them>.")
        available = sorted(k for k, f in self.input_features.items() if f.type is FeatureType.STATE)
        missing = [k for k in self.state_keys if k not in self.input_features]
        if missing:
            raise ValueError(f"state key(s) {missing} are not in the dataset; the grounding targets need them. "
                             f"State features available: {available}. Set --policy.state_keys=[...] accordingly "
                             "(record the dataset with observation.state, or pick the keys that exist).")
        if self.action_feature is None:
            raise ValueError("psg_world_model needs an 'action' feature in the dataset")
        q_dim = self.input_features[self.state_keys[0]].shape[0]
        if self.joint_indices is not None:
            bad = [i for i in self.joint_indices if not 0 <= i < q_dim]
            if bad or not self.joint_indices:
                raise ValueError(f"joint_indices {self.joint_indices} out of range for {self.state_keys[0]} of "
                                 f"size {q_dim}; use indices in 0..{q_dim - 1}")

    # --- the plain-PyTorch model config this resolves to ----------------------------------------------------
    def objective(self):
        obj = load_variant(self.variant, self.num_frames)
        obj.sigreg_weight = self.sigreg_weight
        obj.grounding_weight = self.grounding_weight
        return obj

    def to_world_model_config(self) -> WorldModelConfig:
        self.validate_features()
        cam = self.input_features[self.camera_key]
        state_dim = sum(self.input_features[k].shape[0] for k in self.state_keys)
        q_dim = self.input_features[self.state_keys[0]].shape[0]
        return WorldModelConfig(
            **{name: getattr(self, name) for name in GEOMETRY_FIELDS},
            in_channels=cam.shape[0],
            image_mean=tuple(self.image_mean),
            image_std=tuple(self.image_std),
            num_frames=self.num_frames,
            predictor_dropout=self.predictor_dropout,
            action_dim=self.action_feature.shape[0],
            frameskip=self.frameskip,
            state_dim=state_dim,
            joint_dim=len(self.joint_indices) if self.joint_indices is not None else q_dim,
            grounding_hidden=self.grounding_hidden,
            sigreg_num_proj=self.sigreg_num_proj,
            objective=self.objective(),
        )
