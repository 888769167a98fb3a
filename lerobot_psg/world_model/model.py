"""WorldModel: encoder + action encoder + causal predictor (+ training-only grounding heads).

Tensors in, tensors out: images (B, T, C, H, W), action chunks (B, T-1, frameskip*A), targets (B, T, S).
Turning LeRobot batches into these is the job of `lerobot_psg.pretrain`.
"""

from __future__ import annotations

import torch
from torch import nn

from lerobot_psg.world_model.config import WorldModelConfig
from lerobot_psg.world_model.encoder import GlobalBatchNorm1d, ImageEncoder
from lerobot_psg.world_model.grounding import PairHead, StateHead
from lerobot_psg.world_model.objective import world_model_loss
from lerobot_psg.world_model.predictor import ActionEncoder, Predictor
from lerobot_psg.world_model.sigreg import SIGReg


class WorldModel(nn.Module):
    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        cfg.objective.validate(cfg.num_frames)
        self.cfg = cfg
        self.encoder = ImageEncoder(cfg)
        self.action_encoder = ActionEncoder(cfg.action_chunk_dim, cfg.embed_dim, cfg.action_smoothed_dim)
        self.predictor = Predictor(cfg)
        self.sigreg = SIGReg(cfg.sigreg_num_proj, cfg.sigreg_knots)
        obj = cfg.objective
        self.state_head = StateHead(cfg.embed_dim, cfg.state_dim, cfg.grounding_hidden) if obj.use_state else None
        self.transition_head = (PairHead(cfg.embed_dim, cfg.joint_dim, cfg.grounding_hidden)
                                if obj.horizons else None)
        self.idm_head = PairHead(cfg.embed_dim, cfg.action_chunk_dim, cfg.grounding_hidden) if obj.use_idm else None
        # Per-horizon, per-joint statistics of Delta q (row k-1 = horizon k), set from the dataset before training
        # and saved with the checkpoint.
        self.register_buffer("dq_mean", torch.zeros(cfg.num_frames - 1, cfg.joint_dim))
        self.register_buffer("dq_scale", torch.ones(cfg.num_frames - 1, cfg.joint_dim))

    def use_process_group(self, group=None) -> None:
        """Multi-process training (torch.distributed initialized): SIGReg and the projector's BatchNorm use the
        statistics of the global batch of all ranks of `group` (default: the world), so that with DDP's gradient
        averaging a step equals a 1-process step on the global batch. Every rank must then run `loss` in step."""
        self.sigreg.use_process_group(group)
        for m in self.modules():
            if isinstance(m, GlobalBatchNorm1d):
                m.use_process_group(group)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(images)

    def predict(self, latents: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Teacher-forced one-step prediction: pred[:, i] = F(z_{<=i}, a_{<=i}) ~ z_{i+1}."""
        return self.predictor(latents, self.action_encoder(actions))

    @torch.no_grad()
    def rollout(self, latents: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Autoregressive open-loop rollout.

        latents (B, c, D): observed context z_0..z_{c-1}; actions (B, c + H - 1, chunk): a_0..a_{c+H-2}.
        Returns the H predicted latents z_c..z_{c+H-1}, each predicted from the last <= C latents (observed or
        predicted) and their actions."""
        c = latents.shape[1]
        horizon = actions.shape[1] - c + 1
        if horizon < 1:
            raise ValueError(f"need at least {c} actions for a context of {c} frames, got {actions.shape[1]}")
        window = self.cfg.context_frames
        seq = latents
        out = []
        for step in range(horizon):
            end = c + step  # latents z_0..z_{end-1} are known
            start = max(0, end - window)
            nxt = self.predict(seq[:, start:end], actions[:, start:end])[:, -1:]
            out.append(nxt)
            seq = torch.cat([seq, nxt], dim=1)
        return torch.cat(out, dim=1)

    def loss(self, images: torch.Tensor, actions: torch.Tensor, state: torch.Tensor | None = None,
             joints: torch.Tensor | None = None, valid: torch.Tensor | None = None):
        latents = self.encode(images)
        pred = self.predict(latents[:, :-1], actions)
        return world_model_loss(
            self.cfg.objective, latents, pred, self.sigreg, actions=actions, state=state, joints=joints,
            valid=valid, state_head=self.state_head, transition_head=self.transition_head, idm_head=self.idm_head,
            dq_mean=self.dq_mean, dq_scale=self.dq_scale,
        )
