"""SIGReg: LeJEPA's sketched isotropic Gaussian regularizer (Epps-Pulley test on random 1-D projections).

For each of M random unit directions a, the projected batch h = z a is compared with N(0, 1) through its
empirical characteristic function (ECF):

    EP = N * integral |phi_N(t) - exp(-t^2/2)|^2 exp(-t^2/2) dt,   phi_N(t) = mean_b exp(i t h_b)

integrated with the trapezoid rule on 17 knots over [0, 3] (the integrand is even, so [-3, 3] folds onto it).
Under the null (z ~ N(0, I)) N * E|phi_N - phi|^2 = 1 - exp(-t^2), so the statistic stays O(1) whatever the batch
size; a collapsed or badly scaled batch makes it grow with N.

Multi-process training only has to average the ECF terms (the `reduce_ecf` hook) before the error is formed,
with the global batch size as N, and draw the same projections on every rank (pass a shared `generator`).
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
        # Identity on one process; the distributed version all-reduces (mean) the ECF terms here.
        self.reduce_ecf: Callable[[torch.Tensor], torch.Tensor] = lambda x: x
        self.world_size = 1

    def directions(self, dim: int, device, dtype, generator: torch.Generator | None = None) -> torch.Tensor:
        a = torch.randn(dim, self.num_proj, device=device, dtype=dtype, generator=generator)
        return a / a.norm(dim=0, keepdim=True)

    def forward(self, z: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """z: (N, D) or (T, N, D); the statistic is computed per leading slice over its N samples, then averaged
        over slices and projections. Projections are redrawn on every call."""
        if z.ndim == 2:
            z = z.unsqueeze(0)
        n = z.shape[-2]
        with torch.no_grad():
            a = self.directions(z.shape[-1], z.device, z.dtype, generator)
        x = (z @ a).unsqueeze(-1) * self.t  # (T, N, M, K)
        cos_mean = self.reduce_ecf(torch.cos(x).mean(dim=-3))  # (T, M, K)
        sin_mean = self.reduce_ecf(torch.sin(x).mean(dim=-3))
        err = (cos_mean - self.target_cf) ** 2 + sin_mean**2
        stat = (err @ self.weights) * (n * self.world_size)  # (T, M)
        return stat.mean()
