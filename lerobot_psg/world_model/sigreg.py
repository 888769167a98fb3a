"""SIGReg: LeJEPA's sketched isotropic Gaussian regularizer (Epps-Pulley test on random 1-D projections).

For each of M random unit directions a, the projected batch h = z a is compared with N(0, 1) through its
empirical characteristic function (ECF):

    EP = N * integral |phi_N(t) - exp(-t^2/2)|^2 exp(-t^2/2) dt,   phi_N(t) = mean_b exp(i t h_b)

integrated with the trapezoid rule on 17 knots over [0, 3] (the integrand is even, so [-3, 3] folds onto it).
Under the null (z ~ N(0, I)) N * E|phi_N - phi|^2 = 1 - exp(-t^2), so the statistic stays O(1) whatever the batch
size; a collapsed or badly scaled batch makes it grow with N.

Multi-process training makes the statistic global (`use_process_group`): the ECF terms are averaged across ranks
(the `reduce_ecf` hook) before the error is formed, N is the global batch, and every rank uses rank 0's
projections (the `share_directions` hook). The all-reduce is differentiable and its backward sums the incoming
gradients over ranks, so each rank's latents receive world_size x their share of the global gradient; DDP's
gradient averaging divides that back out, and the parameter gradient equals the 1-process gradient on the global
batch. Every rank must hold the same number of samples (accelerate's default `even_batches` guarantees it).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn


def epps_pulley_weights(knots: int = 17, t_max: float = 3.0) -> tuple[torch.Tensor, torch.Tensor]:
    t = torch.linspace(0.0, t_max, knots)
    dt = t_max / (knots - 1)
    w = torch.full((knots,), 2 * dt)
    w[0] = w[-1] = dt
    return t, w * torch.exp(-0.5 * t**2)


class SIGReg(nn.Module):
    def __init__(self, num_proj: int = 1024, knots: int = 17, t_max: float = 3.0):
        super().__init__()
        if knots % 2 == 0:
            raise ValueError("knots must be odd for the trapezoid rule used here")
        self.num_proj = num_proj
        t, weights = epps_pulley_weights(knots, t_max)
        self.register_buffer("t", t, persistent=False)
        self.register_buffer("weights", weights, persistent=False)
        self.register_buffer("target_cf", torch.exp(-0.5 * t**2), persistent=False)
        # Identity on one process; `use_process_group` all-reduces (mean) the ECF terms here and broadcasts rank 0's
        # projection directions.
        self.reduce_ecf: Callable[[torch.Tensor], torch.Tensor] = lambda x: x
        self.share_directions: Callable[[torch.Tensor], torch.Tensor] = lambda a: a
        self.world_size = 1

    def use_process_group(self, group=None) -> None:
        """Compute the statistic over the global batch of all ranks of `group` (default: the whole world of an
        initialized torch.distributed). Every rank must then call forward in step, with the same shapes."""
        import torch.distributed as dist
        from torch.distributed.nn.functional import all_reduce

        group = dist.group.WORLD if group is None else group
        world_size = dist.get_world_size(group)
        src = dist.get_global_rank(group, 0)

        def reduce_ecf(x: torch.Tensor) -> torch.Tensor:
            # SUM (gloo has no AVG); its backward all-reduces (sums) the gradient, see the module docstring.
            return all_reduce(x, op=dist.ReduceOp.SUM, group=group) / world_size

        def share_directions(a: torch.Tensor) -> torch.Tensor:
            a = a.contiguous()
            dist.broadcast(a, src=src, group=group)
            return a

        self.reduce_ecf, self.share_directions, self.world_size = reduce_ecf, share_directions, world_size

    def directions(self, dim: int, device, dtype, generator: torch.Generator | None = None) -> torch.Tensor:
        a = torch.randn(dim, self.num_proj, device=device, dtype=dtype, generator=generator)
        return a / a.norm(dim=0, keepdim=True)

    def forward(self, z: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """z: (N, D) or (T, N, D); the statistic is computed per leading slice over its N samples, then averaged
        over slices and projections. Projections are redrawn on every call (every rank draws, so each rank's RNG
        advances as on one process; under a process group rank 0's draw is used)."""
        if z.ndim == 2:
            z = z.unsqueeze(0)
        n = z.shape[-2]
        with torch.no_grad():
            a = self.share_directions(self.directions(z.shape[-1], z.device, z.dtype, generator))
        x = (z @ a).unsqueeze(-1) * self.t  # (T, N, M, K)
        cos_mean = self.reduce_ecf(torch.cos(x).mean(dim=-3))  # (T, M, K)
        sin_mean = self.reduce_ecf(torch.sin(x).mean(dim=-3))
        err = (cos_mean - self.target_cf) ** 2 + sin_mean**2
        stat = (err @ self.weights) * (n * self.world_size)  # (T, M)
        return stat.mean()
