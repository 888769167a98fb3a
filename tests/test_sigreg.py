import math

import numpy as np
import torch

from lerobot_psg.world_model.sigreg import SIGReg, epps_pulley_weights


def test_weights_integrate_the_gaussian_window():
    # Folded trapezoid on [0, 3] approximates the integral of exp(-t^2/2) over [-3, 3].
    t, w = epps_pulley_weights(17, 3.0)
    assert t[0] == 0 and t[-1] == 3.0
    exact = math.sqrt(2 * math.pi) * math.erf(3 / math.sqrt(2))
    assert abs(w.sum().item() - exact) < 1e-3


def test_matches_hand_computed_statistic_in_one_dimension():
    # In 1-D the only unit directions are +1 and -1, and the statistic is the same for both, so it is exact.
    z = torch.tensor([[0.5], [-1.0], [2.0], [0.1]])
    stat = SIGReg(num_proj=8)(z).item()
    x = z.numpy()[:, 0]
    t = np.linspace(0, 3, 17)
    dt = 3 / 16
    w = np.full(17, 2 * dt)
    w[0] = w[-1] = dt
    w *= np.exp(-t**2 / 2)
    err = (np.cos(np.outer(x, t)).mean(0) - np.exp(-t**2 / 2)) ** 2 + np.sin(np.outer(x, t)).mean(0) ** 2
    assert abs(stat - len(x) * (err * w).sum()) < 1e-5


def test_low_on_gaussian_high_on_collapsed_or_scaled():
    torch.manual_seed(0)
    reg = SIGReg(num_proj=256)
    # Under the null N * E|phi_N - phi|^2 = 1 - exp(-t^2); its weighted integral is sqrt(2 pi) - sqrt(2 pi / 3).
    floor = math.sqrt(2 * math.pi) - math.sqrt(2 * math.pi / 3)
    gauss = reg(torch.randn(4, 512, 64)).item()
    assert abs(gauss - floor) < 0.2
    collapsed = reg(0.01 * torch.randn(4, 512, 64) + 1.0).item()
    scaled = reg(4.0 * torch.randn(4, 512, 64)).item()
    assert collapsed > 50 * gauss and scaled > 50 * gauss


def test_null_value_does_not_grow_with_batch_size():
    torch.manual_seed(1)
    reg = SIGReg(num_proj=128)
    small = reg(torch.randn(128, 32)).item()
    large = reg(torch.randn(2048, 32)).item()
    assert abs(small - large) < 0.3


def test_reduce_hook_sees_the_ecf_terms_and_world_size_scales():
    reg = SIGReg(num_proj=16)
    seen = []
    reg.reduce_ecf = lambda x: seen.append(x.shape) or x
    z = torch.randn(3, 10, 5)
    base = reg(z, generator=torch.Generator().manual_seed(0)).item()
    assert seen == [(3, 16, 17), (3, 16, 17)]
    reg.world_size = 2  # identity all-reduce of 2 identical ranks: same ECF, twice the global batch
    assert abs(reg(z, generator=torch.Generator().manual_seed(0)).item() - 2 * base) < 1e-5


def test_gradient_flows_to_latents():
    z = torch.randn(2, 64, 8, requires_grad=True)
    SIGReg(num_proj=32)(z).backward()
    assert z.grad is not None and torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0
