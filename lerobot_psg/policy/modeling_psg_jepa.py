"""PSG-JEPA policy: a thin LeRobot policy around `PSGJEPA` (encoder + proprio/task projectors + chunk head).

The policy owns what is about LeRobot's loop (the action queue, the per-camera frame history at eval, loading
the encoder checkpoint, parameter groups); `PSGJEPA` is tensors in, action chunks out.
"""

# No `from __future__ import annotations` here: LeRobot's policy contract reads the `config` annotation of
# `PSGJEPAPolicy.__init__` as the config class itself (tests/test_lerobot_contract.py).
import logging
from collections import deque
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.modeling_act import ACTTemporalEnsembler
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from lerobot_psg.errors import CheckpointError, PSGConfigError
from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig
from lerobot_psg.policy.checks import check_finite
from lerobot_psg.policy.encoded_format import ENCODED_PREFIX, camera_key, chw, encoded_key, read_encoded_meta
from lerobot_psg.policy.head import ActionChunkHead, EnvStateEstimator, ProprioProjector, RunningStandardizer
from lerobot_psg.policy.preloaded import PreloadedEncodedDataset
from lerobot_psg.training_rng import TrainingRNG, TrainingRNGMixin
from lerobot_psg.world_model.encoder import ImageEncoder, check_image_range

logger = logging.getLogger(__name__)

ENCODER_PREFIX = "model.encoder."


class PSGJEPAPolicy(TrainingRNGMixin, PreTrainedPolicy):
    """Grounded JEPA encoder + OFT-style action-chunk head, as a LeRobot policy. Its dropout masks in training come from
    `training_rng` (lerobot_psg/training_rng.py), saved with each checkpoint, so a resumed run draws what the
    uninterrupted run would have."""

    config_class = PSGJEPAConfig
    name = "psg_jepa"

    def __init__(self, config: PSGJEPAConfig, dataset_stats=None, dataset_meta=None,
                 load_encoder_weights: bool = True, **kwargs):
        """`load_encoder_weights=False` (what `from_pretrained` passes) builds the encoder from the geometry saved
        in the config instead of opening `encoder_path`: a full policy checkpoint already holds its weights."""
        if not isinstance(config, PSGJEPAConfig):  # e.g. PSGJEPAPolicy.from_pretrained(<a world model checkpoint>)
            raise CheckpointError(
                f"psg_jepa got a {getattr(config, 'type', type(config).__name__)!r} config: the checkpoint is not a "
                "psg_jepa policy. For a psg_world_model checkpoint, train a policy on its encoder: `lerobot-train "
                "--policy.type=psg_jepa --policy.encoder_path=<that checkpoint>`.")
        super().__init__(config)
        if dataset_meta is not None:
            _use_encoded_dataset(config, getattr(dataset_meta, "root", None))
        config.validate_features()
        self.config = config
        if dataset_meta is not None:
            _check_dataset_has_features(config, dataset_meta)
            if config.task.condition and config.task.names is None:
                config.task.names = [str(t) for t in dataset_meta.tasks.index]

        pretrained_encoder = None
        if config.cameras and config.encoder_path is not None and load_encoder_weights:
            pretrained_encoder = _load_pretrained_encoder(config)
        elif config.cameras and config.encoder.embed_dim is None:
            raise ValueError(
                "this psg_jepa config has encoder_path set but no encoder geometry (embed_dim etc.), so the "
                "encoder can be neither rebuilt nor loaded. Build the policy with load_encoder_weights=True, or "
                "reload it from a checkpoint that lerobot-train wrote.")

        self.model = PSGJEPA(config)
        if pretrained_encoder is not None:
            self.model.encoder.load_state_dict(pretrained_encoder.state_dict(), strict=True)
        if config.freeze_encoder and self.model.encoder is not None:
            self.model.encoder.requires_grad_(False)
        self.training_rng = TrainingRNG()
        # Not a module or buffer: the preloaded dataset is training data, never part of the checkpoint.
        self._preloaded = None
        if config.preload_encoded and dataset_meta is not None:
            self._preloaded = PreloadedEncodedDataset(config, dataset_meta.root, dataset_meta.stats)
            logger.info("Preloaded %d frames of the encoded dataset %s", len(self._preloaded), dataset_meta.root)
        self.reset()

    # --- loading -----------------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: PSGJEPAConfig | None = None, **kwargs):
        from huggingface_hub.errors import HfHubHTTPError, HFValidationError, LocalEntryNotFoundError

        from lerobot_psg.pretrain.loading import hub_not_reachable

        try:
            # The checkpoint's model.safetensors holds the (possibly fine-tuned) encoder: never refetch encoder_path.
            if config is not None:
                _refuse_new_encoder_path(pretrained_name_or_path, config, kwargs)
            kwargs.setdefault("load_encoder_weights", False)
            return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)
        except (HfHubHTTPError, HFValidationError, LocalEntryNotFoundError, FileNotFoundError) as e:
            if Path(pretrained_name_or_path).is_dir() or isinstance(e, CheckpointError):
                raise
            raise hub_not_reachable(str(pretrained_name_or_path), e) from None

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        from lerobot_psg.pretrain.loading import load_checked, read_weights

        # LeRobot only logs missing or unexpected weights; a policy with a silently re-initialized encoder or head
        # would act randomly. Weights of another shape, or a truncated file, must not surface as torch's errors.
        load_checked(model, read_weights(model_file), model_file, what="this psg_jepa config (config.json)")
        return model

    # --- LeRobot contract ----------------------------------------------------------------------------------
    def get_optim_params(self) -> list[dict]:
        encoder = [p for n, p in self.named_parameters() if n.startswith(ENCODER_PREFIX) and p.requires_grad]
        rest = [p for n, p in self.named_parameters() if not n.startswith(ENCODER_PREFIX) and p.requires_grad]
        groups = [{"params": rest}]
        if encoder:
            groups.append({"params": encoder, "lr": self.config.resolved_encoder_lr})
        return groups

    def train(self, mode: bool = True):
        super().train(mode)
        if self.model.encoder is None:
            return self
        if self.config.freeze_encoder:
            # A frozen encoder also keeps its BatchNorm statistics: they are part of what was pretrained.
            self.model.encoder.eval()
        else:
            # Fine-tuning keeps the projector's BatchNorm on its pretrained running statistics (its affine weights
            # still train). In train mode it would normalize each batch by that batch's own moments, so the latents
            # the head learns from would shift at the first step and differ from the ones it meets at eval.
            for module in self.model.encoder.modules():
                if isinstance(module, nn.modules.batchnorm._BatchNorm):
                    module.eval()
        return self

    def reset(self):
        """Called by lerobot-eval at every episode start."""
        self._action_queue: deque[Tensor] = deque([], maxlen=self.config.n_action_steps)
        self._ensembler = None
        if self.config.temporal_ensemble_coeff is not None:
            self._ensembler = ACTTemporalEnsembler(self.config.temporal_ensemble_coeff, self.config.chunk_size)
        # Per camera, the last frame_gap + 1 frames; the oldest is the "earlier" frame of the next query. At an
        # episode start it is the first frame repeated, which is what the dataset's padded windows hold too.
        self._frame_history: dict[str, deque[Tensor]] = {
            key: deque([], maxlen=self.config.frame_gap + 1) for key in self.config.cameras
        }

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One action per env step; a chunk is predicted every `n_action_steps` steps. Every observation is
        checked, also when the action comes from the queue: one with NaN or inf, or of another shape than the
        episode's so far, is refused (ValueError) before it changes the queue or the frame history."""
        self.eval()
        self._check_observation(batch)
        self._remember_frames(batch)  # every step, so the earlier frame is exactly frame_gap steps back
        if self._ensembler is not None or len(self._action_queue) == 0:
            batch = dict(batch)
            for key, history in self._frame_history.items():
                batch[key] = torch.stack([history[0], history[-1]], dim=1)
            if self._ensembler is not None:  # a chunk every step, averaged with the earlier ones (ACT)
                return self._ensembler.update(self.predict_action_chunk(batch))
            actions = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(actions.transpose(0, 1))
        return self._action_queue.popleft()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, chunk_size, action_dim), normalized. Cameras given as (B, C, H, W) count as a still scene (both
        frames equal); (B, 2, C, H, W) are (earlier, current). Never NaN: non-finite inputs are refused, and a
        non-finite result (weights that hold NaN) raises instead of reaching the robot."""
        self.eval()
        chunk = self._predict(batch)[0]
        if not torch.isfinite(chunk).all():
            raise FloatingPointError(
                "psg_jepa computed NaN or inf actions from finite inputs: its weights hold NaN or inf (a training run "
                "that diverged, or a damaged checkpoint). No action is returned; evaluate an earlier checkpoint "
                "(checkpoints/<step>/pretrained_model).")
        return chunk

    @torch.no_grad()
    def estimate_env_state(self, batch: dict[str, Tensor]) -> Tensor:
        """The env state (object poses) this policy estimates from the cameras of `batch`: (B, env_state_dim),
        normalized as its preprocessor normalizes `observation.environment_state` (times that feature's std, plus its
        mean, gives the pose). Only the cameras are read, as `predict_action_chunk` reads them: (B, C, H, W) a still
        scene, (B, 2, C, H, W) the (earlier, current) frames, a frame of another size resized to the training
        frames' first. What the head reads in place of the env state at eval (env_state=estimate or
        estimate+visual)."""
        if self.model.env_state_estimator is None:
            raise ValueError(f"this psg_jepa policy does not estimate {OBS_ENV_STATE} (--policy.env_state="
                             f"{self.config.env_state}): train one with --policy.env_state=estimate")
        self.eval()
        return self.model.estimate_env_state(self.model.encode(self._camera_inputs(batch)))

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        with self.training_randomness():
            if self._preloaded is not None:
                return self._forward_preloaded(batch)
            labels = self._env_state_labels(batch) if self.config.estimates_env_state else None
            actions_hat, estimate = self._predict(batch, env_state_labels=labels)
        if ACTION not in batch:
            raise ValueError(f"training psg_jepa needs the batch's '{ACTION}' chunk (B, chunk_size, action_dim), which "
                             f"lerobot-train builds from the dataset's action feature; this batch has {sorted(batch)}")
        return self.training_loss(actions_hat, batch[ACTION], batch.get("action_is_pad"), estimate, labels,
                                  batch.get("index"))

    def training_loss(self, actions_hat: Tensor, actions: Tensor, is_pad: Tensor | None,
                      estimate: Tensor | None = None, env_state: Tensor | None = None, index=None
                      ) -> tuple[Tensor, dict]:
        """The L1 of the action chunk [+ env_state_loss_weight * the MSE of the estimated env state], and what
        lerobot-train logs of it. Every training path (lerobot-train on images, on encoded data, preloaded) goes
        through here."""
        loss = self._l1_loss(actions_hat, actions, is_pad, index)
        info = {"l1_loss": loss.item()}
        if estimate is not None:
            env_loss = F.mse_loss(estimate, env_state.to(estimate.dtype))
            loss = loss + self.config.env_state_loss_weight * env_loss
            info["env_state_loss"] = env_loss.item()
        return loss, info

    def _env_state_labels(self, batch: dict[str, Tensor]) -> Tensor:
        """The recorded env state of the batch's current step, normalized: the estimator's training label."""
        dtype = next(self.model.head.parameters()).dtype
        return _current(batch, OBS_ENV_STATE, f"env_state={self.config.env_state}",
                        "Train on a dataset recorded with the object poses (lerobot-psg-record --env_state).",
                        self.config.env_state_feature, dtype)

    def _l1_loss(self, actions_hat: Tensor, actions: Tensor, is_pad: Tensor | None, index=None) -> Tensor:
        """The training loss, refusing targets that would turn the weights into NaN at the optimizer step."""
        if tuple(actions.shape) != tuple(actions_hat.shape):
            raise ValueError(
                f"the batch's {ACTION} has shape {tuple(actions.shape)}, but this policy predicts chunks of "
                f"{tuple(actions_hat.shape)} (B, chunk_size={self.config.chunk_size}, action_dim): the dataset's "
                "action size or window does not fit the policy config (a --policy.path checkpoint trained on "
                "another dataset?). Train a new policy on this dataset with --policy.type=psg_jepa.")
        check_finite(actions, ACTION, index)
        l1_loss = chunk_l1_loss(actions_hat, actions, is_pad)
        if not torch.isfinite(l1_loss):
            raise FloatingPointError(
                f"psg_jepa's L1 loss is {l1_loss.detach().item()} from finite inputs: training diverged. Training "
                "stopped before the optimizer step; the last saved checkpoint is untouched. Lower "
                "--policy.optimizer_lr, or resume from the last checkpoint.")
        return l1_loss

    def _forward_preloaded(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """The batch only names its frames; their windows come from the preloaded encoded dataset."""
        if "index" not in batch:
            raise ValueError("--policy.preload_encoded=true needs each sample's dataset 'index' in the batch (what "
                             "LeRobotDataset returns); this batch has none")
        cfg = self.config
        visual, state, env_state, actions, is_pad = self._preloaded.windows(batch["index"], cfg.frame_gap,
                                                                           cfg.chunk_size)
        task_ids = self._task_ids(batch.get("task"), len(actions), actions.device) if cfg.task.condition else None
        device = next(self.model.head.parameters()).device
        # No per-step NaN check of the inputs: PreloadedEncodedDataset checked every frame once, when it loaded.
        visual, state, env_state, actions, is_pad = [None if x is None else x.to(device)
                                                     for x in (visual, state, env_state, actions, is_pad)]
        actions_hat, estimate = self.model.decode_with_estimate(visual, state, env_state, task_ids)
        return self.training_loss(actions_hat, actions, is_pad, estimate, env_state, batch["index"])

    # --- batch -> tensors --------------------------------------------------------------------------------
    def _predict(self, batch: dict[str, Tensor], env_state_labels: Tensor | None = None
                 ) -> tuple[Tensor, Tensor | None]:
        """(chunk, estimated env state or None) for a batch of camera frames, or of a `lerobot-psg-encode`
        dataset's encoder outputs. `env_state_labels`: the recorded env state the head reads in training when the
        policy estimates it."""
        encoded = [encoded_key(k) for k in self.config.cameras]
        if encoded and all(k in batch for k in encoded):
            _, state, env_state, task_ids = self._model_inputs(batch, with_images=False)
            visual = self._encoded_visual(batch, encoded)
        else:
            images, state, env_state, task_ids = self._model_inputs(batch)
            if self.training and self.config.random_shift > 0:
                images = [random_shift(x, self.config.random_shift) for x in images]
            visual = self.model.encode(images)
        if env_state_labels is not None:
            env_state = env_state_labels
        return self.model.decode_with_estimate(visual, state, env_state, task_ids)

    def _encoded_visual(self, batch: dict[str, Tensor], keys: list[str]) -> Tensor:
        """(B, 2, F) flattened encoder outputs per camera -> what `PSGJEPA.encode` returns."""
        shape = self.model.visual_readout.frame_shape(self.model.encoder)
        out = []
        for key in keys:
            x = _tensor(batch[key], key)
            check_finite(x, key, batch.get("index"))
            if x.ndim == 2:  # one frame: a still scene, as for images
                x = torch.stack([x, x], dim=1)
            if x.shape[-1] != int(np.prod(shape)):
                raise ValueError(f"{key} has {x.shape[-1]} values per frame, this policy's encoder and readout "
                                 f"give {int(np.prod(shape))} {shape}: encode the dataset with the policy's "
                                 "encoder and readout (lerobot-psg-encode --visual_readout)")
            out.append(x.reshape(x.shape[0], x.shape[1], *shape))
        return torch.stack(out, dim=1)

    def _check_observation(self, batch: dict[str, Tensor]) -> None:
        """What select_action refuses: missing or non-tensor inputs, NaN or inf, a frame whose shape differs from the
        episode's earlier frames (which it is stacked with), a state of another size."""
        _check_cameras_present(self.config, batch)
        for key, history in self._frame_history.items():
            frame = _tensor(batch[key], key)
            if frame.ndim != 4:
                raise ValueError(f"select_action expects one frame per camera, (B, C, H, W); got {key} of shape "
                                 f"{tuple(frame.shape)}")
            if history and history[-1].shape[0] != frame.shape[0]:
                raise ValueError(f"batch size changed from {history[-1].shape[0]} to {frame.shape[0]} within an "
                                 "episode; call policy.reset() when the env is reset")
            if history and history[-1].shape != frame.shape:
                raise ValueError(
                    f"{key} changed from {tuple(history[-1].shape)} to {tuple(frame.shape)} within an episode; the "
                    "policy pairs each frame with the one frame_gap steps earlier, so a camera keeps its resolution "
                    "and channels for an episode (call policy.reset() when the env is reset)")
            channels = self.config.input_features[key].shape[0]
            if frame.shape[1] != channels:
                raise ValueError(
                    f"{key} has {frame.shape[1]} channels (shape {tuple(frame.shape)}), but the policy was trained on "
                    f"{channels}-channel frames; images must be channel-first, (B, C, H, W)")
            if frame.is_floating_point():
                check_finite(frame, key)
                check_image_range(frame, key)
        self._vector_inputs(batch)

    def _remember_frames(self, batch: dict[str, Tensor]) -> None:
        for key, history in self._frame_history.items():
            frame = batch[key]
            if not history:
                history.extend([frame] * self.config.frame_gap)
            history.append(frame)

    def _model_inputs(self, batch: dict[str, Tensor], with_images: bool = True):
        """LeRobot batch -> (images per camera, state, env_state, task ids), what `PSGJEPA.forward` takes."""
        cfg = self.config
        images = self._camera_inputs(batch) if with_images else []
        state, env_state = self._vector_inputs(batch)
        task_ids = None
        if cfg.task.condition:
            first = next(x for x in (*images, state, env_state, batch.get(ACTION)) if x is not None)
            task_ids = self._task_ids(batch.get("task"), first.shape[0], first.device)
        return images, state, env_state, task_ids

    def _camera_inputs(self, batch: dict[str, Tensor]) -> list[Tensor]:
        """The batch's frames of each of the policy's cameras as (B, 2, C, H, W) (earlier, current), checked and at
        the training frames' size."""
        _check_cameras_present(self.config, batch)
        images = []
        for key in self.config.cameras:
            x = _tensor(batch[key], key)
            if x.ndim == 4:
                x = torch.stack([x, x], dim=1)
            if x.ndim != 5 or x.shape[1] != 2:
                raise ValueError(f"{key}: expected (B, C, H, W) or (B, 2, C, H, W) (earlier, current frame), got "
                                 f"{tuple(x.shape)}")
            if x.is_floating_point():
                check_finite(x, key, batch.get("index"))
            images.append(self._at_training_size(x, key))
        return images

    def _at_training_size(self, x: Tensor, key: str) -> Tensor:
        """(B, 2, C, H, W) frames of camera `key`, resized to its training frames' (H, W) when they differ and
        `match_training_frame_size`: the same frames, rendered larger, then reach the encoder and the thumbnail
        through the resize the training frames went through (docs/results.md section 12)."""
        feature = self.config.input_features.get(key)
        if not self.config.match_training_frame_size or feature is None or len(feature.shape) != 3:
            return x
        hw = tuple(feature.shape[1:])
        if tuple(x.shape[-2:]) == hw:
            return x
        b, t, c = x.shape[:3]
        flat = x.reshape(b * t, c, *x.shape[-2:])
        flat = flat.float() / 255.0 if flat.dtype == torch.uint8 else flat
        smaller = flat.shape[-2] >= hw[0] and flat.shape[-1] >= hw[1]
        flat = (F.interpolate(flat, size=hw, mode="area") if smaller
                else F.interpolate(flat, size=hw, mode="bilinear", antialias=True, align_corners=False).clamp(0, 1))
        return flat.reshape(b, t, c, *hw)

    def _vector_inputs(self, batch: dict[str, Tensor]) -> tuple[Tensor | None, Tensor | None]:
        """(state, env_state) at the current step, checked and in the head's dtype; None where not used."""
        cfg = self.config
        dtype = next(self.model.head.parameters()).dtype
        state = _current(batch, OBS_STATE, "use_proprio=true",
                         "Use an env that reports the robot state (for gym-aloha: obs_type=pixels_agent_pos).",
                         cfg.robot_state_feature, dtype) if cfg.uses_proprio else None
        env_state = _current(batch, OBS_ENV_STATE, "env_state=input",
                             "Use an env that reports the object poses (aloha_fast: --env.include_env_state=true).",
                             cfg.env_state_feature, dtype) if cfg.uses_env_state else None
        return state, env_state

    def _task_ids(self, tasks, batch_size: int, device) -> Tensor:
        names = self.config.task.names or []
        if tasks is None:
            raise ValueError("--policy.task.condition=true but the batch has no 'task' strings")
        if isinstance(tasks, str):
            tasks = [tasks] * batch_size
        unknown = sorted({t for t in tasks if t not in names})
        if unknown:
            raise ValueError(f"task(s) {unknown} were not in the training data; known tasks: {names}")
        return torch.tensor([names.index(t) for t in tasks], device=device)


class PSGJEPA(nn.Module):
    """Encoder over (earlier, current) frames of each camera, [+ proprio, + env state, + task] -> action chunk."""

    def __init__(self, config: PSGJEPAConfig):
        super().__init__()
        self.config = config
        # `readout` is the readout's trainable part (the patch pool; None for the others), under the name the
        # checkpoints' weights have; `visual_readout` says what the head reads of the encoder.
        self.visual_readout = config.readout.build()
        self.encoder = self.readout = None
        in_dim = 0
        if config.cameras:
            self.encoder = ImageEncoder(config.encoder.world_model_config(config.image_channels))
            self.readout = self.visual_readout.pool(self.encoder)
            visual_dim = len(config.cameras) * 2 * self.visual_readout.features_per_frame(self.encoder, self.readout)
            if config.head_reads_visual_features:
                in_dim += visual_dim
        self.visual_norm = RunningStandardizer(visual_dim) if config.cameras and config.head.normalize_visual else None
        self.proprio_projector = self.env_state_projector = self.env_state_estimator = None
        projected = config.head.proprio_hidden_dim
        if config.uses_proprio:
            self.proprio_projector = ProprioProjector(config.robot_state_feature.shape[0], projected)
            in_dim += projected
        if config.estimates_env_state:
            self.env_state_estimator = EnvStateEstimator(visual_dim, config.env_state_feature.shape[0])
        if config.trains_on_env_state:  # the head reads the env state, observed or estimated
            self.env_state_projector = ProprioProjector(config.env_state_feature.shape[0], projected)
            in_dim += projected
        self.task_embedding = None
        if config.task.condition:
            if not config.task.names:
                raise ValueError("--policy.task.condition=true needs the dataset's task list (build the policy with "
                                 "dataset_meta, as lerobot-train does, or set --policy.task.names=[...])")
            self.task_embedding = nn.Embedding(len(config.task.names), config.task.embed_dim)
            in_dim += config.task.embed_dim
        self.head = ActionChunkHead(in_dim, config.chunk_size, config.action_feature.shape[0],
                                    config.head.hidden_dim, config.head.num_blocks, config.head.dropout)

    def encode(self, images: list[Tensor]) -> Tensor | None:
        """List over cameras of (B, 2, C, H, W) -> what the encoder contributes, before anything trainable of the
        policy: (B, cameras, 2, *frame_shape) (lerobot_psg/policy/readout.py: latents for "cls", ViT tokens for
        "patches"). None without cameras. With a frozen encoder this is fixed per frame, so it can be computed once and reused
        (lerobot-psg-encode, `lerobot_psg.policy.encoded_dataset`)."""
        if self.encoder is None:
            return None
        frozen = self.config.freeze_encoder
        with torch.set_grad_enabled(torch.is_grad_enabled() and not frozen):
            # One call per camera: cameras may differ in resolution; the encoder resizes each itself.
            return torch.stack([self.visual_readout.encode(self.encoder, x) for x in images], dim=1)

    def forward(self, images: list[Tensor], state: Tensor | None = None, env_state: Tensor | None = None,
                task_ids: Tensor | None = None) -> Tensor:
        return self.decode(self.encode(images), state, env_state, task_ids)

    def decode(self, visual: Tensor | None, state: Tensor | None = None, env_state: Tensor | None = None,
               task_ids: Tensor | None = None) -> Tensor:
        """`encode`'s output [+ state, env state, task ids] -> (B, chunk_size, action_dim)."""
        return self.decode_with_estimate(visual, state, env_state, task_ids)[0]

    def decode_with_estimate(self, visual: Tensor | None, state: Tensor | None = None,
                             env_state: Tensor | None = None, task_ids: Tensor | None = None
                             ) -> tuple[Tensor, Tensor | None]:
        """(action chunk, env state estimated from `visual` or None). With an estimated env state the head reads
        `env_state` when given (the recorded pose, in training) and the estimate otherwise (at eval); the estimate
        is detached there, so the action loss does not train the estimator: only its own loss does."""
        features, estimate = [], None
        if visual is not None:
            visual_features = self._visual_features(visual)
            if self.config.head_reads_visual_features:
                features.append(visual_features)
            if self.env_state_estimator is not None:
                estimate = self.env_state_estimator(visual_features)
                if env_state is None:
                    env_state = estimate.detach()
        if self.proprio_projector is not None:
            features.append(self.proprio_projector(state))
        if self.env_state_projector is not None:
            features.append(self.env_state_projector(env_state))
        if self.task_embedding is not None:
            features.append(self.task_embedding(task_ids))
        return self.head(torch.cat(features, dim=-1)), estimate

    def estimate_env_state(self, visual: Tensor) -> Tensor:
        """`encode`'s output -> the estimated env state (B, env_state_dim), normalized."""
        return self.env_state_estimator(self._visual_features(visual))

    def _visual_features(self, visual: Tensor) -> Tensor:
        """`encode`'s output -> (B, F): what the head (and the env-state estimator) reads of every camera and frame,
        z-scored with --policy.head.normalize_visual."""
        features = self.visual_readout.decode(self.encoder, self.readout, visual, not self.config.freeze_encoder)
        return features if self.visual_norm is None else self.visual_norm(features)


def random_shift(frames: Tensor, pad: int) -> Tensor:
    """DrQ's augmentation: pad each sample's (B, T, C, H, W) frames by `pad` pixels (edge replicated), then crop a
    random window of the original size. The T frames of a sample share one shift, so the motion between them is
    kept; samples get their own shifts. Integer pixel shifts, no interpolation."""
    b, t, c, h, w = frames.shape
    padded = F.pad(frames.reshape(b, t * c, h, w).float(), (pad, pad, pad, pad), mode="replicate")
    dy, dx = torch.randint(0, 2 * pad + 1, (2, b), device=frames.device)
    rows = (dy[:, None] + torch.arange(h, device=frames.device))[:, None, :, None].expand(b, t * c, h, w + 2 * pad)
    cropped = padded.gather(2, rows)
    cols = (dx[:, None] + torch.arange(w, device=frames.device))[:, None, None, :].expand(b, t * c, h, w)
    return cropped.gather(3, cols).reshape(b, t, c, h, w).to(frames.dtype)


def chunk_l1_loss(actions_hat: Tensor, actions: Tensor, action_is_pad: Tensor | None = None) -> Tensor:
    """Mean absolute error over the (B, chunk, A) chunk, skipping the steps that `action_is_pad` (B, chunk) marks:
    past an episode's end the dataset repeats its last action, which is padding, not a target."""
    abs_err = F.l1_loss(actions_hat, actions, reduction="none")
    if action_is_pad is None:
        return abs_err.mean()
    valid = ~action_is_pad.unsqueeze(-1)
    return (abs_err * valid).sum() / (valid.sum() * abs_err.shape[-1]).clamp_min(1)


# --- checks with actionable errors ---------------------------------------------------------------------------
def _current(batch: dict[str, Tensor], key: str, flag: str, fix: str, feature: PolicyFeature,
             dtype: torch.dtype) -> Tensor:
    """The current value of a vector observation; (B, 2, S) from the dataset's two-frame window -> (B, S), in the
    model's dtype (a float64 or integer state is a number all the same)."""
    if key not in batch:
        raise ValueError(f"this policy was trained with '{key}' ({flag}) but the observation has no such key (got "
                         f"{sorted(batch)}). {fix}")
    given = _tensor(batch[key], key)
    x = given[:, -1] if given.ndim == 3 else given
    size = feature.shape[0]
    if x.ndim != 2 or x.shape[-1] != size:
        hint = (f"Add the batch dimension: {key} of shape (B, {size})." if given.ndim == 1 and len(given) == size else
                "Evaluate with the robot or env the policy was trained on (the same state layout).")
        raise ValueError(f"{key} has shape {tuple(given.shape)}, but this policy was trained on {size} values of it "
                         f"per step: expected (B, {size}) (or (B, 2, {size}), the dataset's window). {hint}")
    check_finite(x, key, batch.get("index"))
    return x.to(dtype)


def _tensor(x, key: str) -> Tensor:
    if not torch.is_tensor(x):
        raise TypeError(f"{key} is a {type(x).__name__}, not a torch.Tensor. psg_jepa takes LeRobot batches of "
                        "tensors with a batch dimension (lerobot-eval's preprocessor builds them from the env's "
                        "observations; by hand: torch.as_tensor(x).unsqueeze(0)).")
    return x


def _check_cameras_present(config: PSGJEPAConfig, batch: dict) -> None:
    missing = [k for k in config.cameras if k not in batch]
    if missing:
        given = sorted(k for k in batch if k.startswith("observation.images."))
        raise ValueError(
            f"camera(s) {missing} that this policy was trained on are missing from the observation (cameras "
            f"given: {given}). Evaluate with an env that renders them (e.g. --env.cameras=[...] for aloha_fast), "
            "or map differently named cameras with --rename_map='{\"observation.images.<env cam>\": "
            f"\"{missing[0]}\"}}'.")


def _check_dataset_has_features(config: PSGJEPAConfig, dataset_meta) -> None:
    """The config may come from a file or an earlier checkpoint; its declared inputs must exist in the dataset."""
    needed = (list(config.cameras) + ([OBS_STATE] if config.uses_proprio else [])
              + ([OBS_ENV_STATE] if config.trains_on_env_state else []) + [ACTION])
    missing = [k for k in needed if k not in dataset_meta.features and encoded_key(k) not in dataset_meta.features]
    if missing:
        raise ValueError(
            f"the dataset {getattr(dataset_meta, 'repo_id', '')} lacks feature(s) {missing} that this psg_jepa "
            f"config declares (dataset features: {sorted(dataset_meta.features)}). Use a dataset that has them, "
            "or adjust --policy.camera_keys / --policy.use_proprio=false.")
    # Same keys, other sizes (a checkpoint's config meeting another robot's dataset): torch would fail mid-step,
    # or worse, broadcast an action of another size into the loss.
    declared = {**config.input_features, **config.output_features}
    for key in needed:
        feature, shape = declared.get(key), dataset_meta.features.get(key, {}).get("shape")
        if feature is None or shape is None:
            continue
        if feature.type is FeatureType.VISUAL:
            given, expected, what = chw(dataset_meta.features[key])[0], feature.shape[0], "channels"
        else:
            given, expected, what = tuple(shape), tuple(feature.shape), "shape"
        if given != expected:
            raise ValueError(
                f"the dataset {getattr(dataset_meta, 'repo_id', '')} has {key} with {what} {given}, but this "
                f"psg_jepa config (from a checkpoint's config.json?) was built for {expected}. Train a new policy on "
                "this dataset (--policy.type=psg_jepa instead of --policy.path), or use the dataset the checkpoint "
                "was trained on.")


def _use_encoded_dataset(config: PSGJEPAConfig, root) -> None:
    """Training on a `lerobot-psg-encode` dataset: check it was encoded by this policy's frozen encoder and readout,
    then declare the cameras it was encoded from as the policy's inputs (so the checkpoint is an image policy)."""
    encoded = [k for k in config.input_features if k.startswith(ENCODED_PREFIX)]
    if not encoded:
        return
    meta = read_encoded_meta(root)
    source = f"the encoded dataset {root}"
    if not meta:
        raise ValueError(f"{source} has {encoded} but no meta/psg_encoded.json: write it with lerobot-psg-encode")
    from lerobot_psg.pretrain.loading import resolve_checkpoint_dir

    if config.encoder_path is None:
        raise PSGConfigError(f"{source} holds outputs of the encoder {meta['encoder']}: pass "
                             f"--policy.encoder_path={meta['encoder']}")
    if resolve_checkpoint_dir(config.encoder_path, config.encoder_revision).resolve() != Path(meta["encoder"]):
        raise PSGConfigError(f"{source} was encoded by {meta['encoder']}, not by --policy.encoder_path="
                             f"{config.encoder_path}: pass that encoder, or re-encode with lerobot-psg-encode")
    if not config.freeze_encoder:
        raise PSGConfigError(f"{source} holds a frozen encoder's outputs; train on it with "
                             "--policy.freeze_encoder=true (to fine-tune the encoder, train on the image dataset)")
    config.readout.build().check_stored(meta, source)
    features = {k: f for k, f in config.input_features.items() if not k.startswith(ENCODED_PREFIX)}
    for key in encoded:
        features[camera_key(key)] = PolicyFeature(type=FeatureType.VISUAL, shape=tuple(meta["cameras"][camera_key(key)]))
    config.input_features = features


def _same_source(a: str | None, b: str | None) -> bool:
    if a is None or b is None:
        return a == b
    if Path(a).exists() and Path(b).exists():
        return Path(a).resolve() == Path(b).resolve()
    return str(a) == str(b)


def _refuse_new_encoder_path(pretrained_name_or_path, config: PSGJEPAConfig, kwargs: dict) -> None:
    """`--policy.path=<psg_jepa checkpoint> --policy.encoder_path=<other>` would silently keep the checkpoint's
    encoder (its weights are in model.safetensors); say so instead of training on the wrong encoder. Also refuses a
    dataset whose action size differs from the checkpoint's."""
    hub_kwargs = {k: kwargs[k] for k in ("revision", "cache_dir", "local_files_only", "token") if k in kwargs}
    saved = PSGJEPAConfig.from_pretrained(pretrained_name_or_path, **hub_kwargs)
    if not _same_source(saved.encoder_path, config.encoder_path):
        raise PSGConfigError(
            f"--policy.encoder_path={config.encoder_path} cannot replace the encoder of the policy checkpoint "
            f"{pretrained_name_or_path}: its model.safetensors already holds the encoder it was trained with (from "
            f"{saved.encoder_path}). Drop --policy.encoder_path to go on with that encoder, or start a new policy "
            f"on the other one: lerobot-train --policy.type=psg_jepa --policy.encoder_path={config.encoder_path}")
    # LeRobot's make_policy takes the action feature from the dataset, even for a checkpoint: another robot's action
    # size would surface as tensors of another shape in model.safetensors.
    saved_action, action = saved.action_feature, config.action_feature
    if saved_action is not None and action is not None and tuple(saved_action.shape) != tuple(action.shape):
        raise PSGConfigError(
            f"the policy checkpoint {pretrained_name_or_path} predicts {saved_action.shape[0]}-dim actions, but the "
            f"dataset's action has {action.shape[0]}: its head cannot act for this robot. Train a new policy on this "
            "dataset: lerobot-train --policy.type=psg_jepa (with --policy.encoder_path=<a psg_world_model checkpoint> "
            "to start from a pretrained encoder).")


def _load_pretrained_encoder(config: PSGJEPAConfig) -> ImageEncoder:
    """Open the pretraining checkpoint, check it fits this policy, copy its geometry into the config."""
    from lerobot_psg.pretrain.loading import load_config, load_encoder

    wm_config, ckpt = load_config(config.encoder_path, config.encoder_revision)
    wm = wm_config.to_world_model_config()
    source = f"encoder checkpoint {config.encoder_path}"
    camera = wm_config.camera_key
    if wm.in_channels != config.image_channels:
        raise ValueError(
            f"{source} was pretrained on {wm.in_channels}-channel images ({camera}), but this policy's cameras "
            f"{config.cameras} have {config.image_channels} channels. Pretrain an encoder on this kind of camera, "
            "or pick matching cameras with --policy.camera_keys=[...].")
    if camera not in config.cameras and not config.allow_encoder_camera_mismatch:
        raise ValueError(
            f"{source} was pretrained on camera {camera!r}, which is not among this policy's cameras "
            f"{config.cameras}. Use a dataset with that camera (or --rename_map it), include it in "
            "--policy.camera_keys, or pass --policy.allow_encoder_camera_mismatch=true to apply the encoder to "
            "other views anyway.")
    config.encoder.read_from(wm, camera, source)
    encoder = load_encoder(ckpt)
    logger.info("Loaded the %s encoder (latent %d, %d px) from %s", wm_config.variant, encoder.latent_dim,
                wm.image_size, ckpt)
    return encoder
