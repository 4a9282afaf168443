"""The GUPNet formulas against hand computations and sampling.

- geometric depth ``f h3d / h2d`` and its propagated log-variance (hand numbers; a Monte Carlo
  estimate of the variance of ``f h3d / h2d`` for a Laplacian ``h3d``);
- the combination of two independent log-variances (hand numbers);
- the learned depth term ``1 / (sigmoid(x) + 1e-6) - 1`` (hand numbers);
- the heading bins (hand cases, including the bin edges) and their inverse;
- back-projection against a hand-inverted pinhole projection;
- the Laplacian NLL against hand numbers and ``torch.distributions.Laplace``;
- CenterNet's heatmap radius against hand numbers.
"""

from __future__ import annotations

import math

import pytest
import torch

from mogde_plugin.geometry.box3d_coding import (
    bin_to_heading,
    geometric_depth,
    geometric_depth_log_variance,
    heading_to_bin,
    sum_log_variance,
    unproject,
)
from mogde_plugin.models.cores.centernet_targets import centernet_gaussian_radius
from mogde_plugin.models.cores.gupnet.coder import depth_bias_from_logit
from mogde_plugin.models.losses.laplacian_loss import (
    MoGDELaplacianAleatoricLoss,
    laplacian_aleatoric_nll,
)

T = torch.tensor


def D(x) -> torch.Tensor:
    """A float64 tensor."""
    return torch.tensor(x, dtype=torch.float64)


def test_geometric_depth_by_hand() -> None:
    # f = 721.5377 px, a 1.5 m high car 50 px high: 721.5377 * 1.5 / 50 = 21.646131 m
    z = geometric_depth(T([1.5]), T([50.0]), T([721.5377]))
    assert float(z) == pytest.approx(21.646131, abs=1e-5)
    # h2d below 1 px is clamped to 1 px: 721.5377 * 1.5 / 1
    z = geometric_depth(T([1.5]), T([0.2]), T([721.5377]))
    assert float(z) == pytest.approx(1082.30655, abs=1e-4)


def test_geometric_log_variance_by_hand() -> None:
    # log Var h3d = -4 (sigma_h = e^-2 = 0.1353 m); f / h2d = 721.5377 / 50 = 14.430754
    # log Var z = -4 + 2 ln(14.430754) = -4 + 2 * 2.669362 = 1.338723
    s = geometric_depth_log_variance(T([-4.0]), T([50.0]), T([721.5377]))
    assert float(s) == pytest.approx(1.338723, abs=1e-5)


def test_geometric_log_variance_matches_sampling() -> None:
    # h3d ~ Laplace(1.5, b): Var = 2 b^2; sample z = f h3d / h2d and compare its variance
    gen = torch.Generator().manual_seed(0)
    b, f, h2d = 0.08, 721.5377, 37.0
    u = torch.rand(400_000, generator=gen, dtype=torch.float64) - 0.5
    h3d = 1.5 - b * torch.sign(u) * torch.log1p(-2 * u.abs())
    z = geometric_depth(h3d, torch.full_like(h3d, h2d), torch.full_like(h3d, f))
    predicted = geometric_depth_log_variance(
        torch.tensor(math.log(2 * b * b), dtype=torch.float64),
        torch.tensor(h2d, dtype=torch.float64),
        torch.tensor(f, dtype=torch.float64),
    )
    assert float(torch.log(z.var())) == pytest.approx(float(predicted), abs=0.02)


def test_sum_log_variance_by_hand() -> None:
    # Var 1 and Var 3 -> Var 4: log 4 = 1.386294
    s = sum_log_variance(T([0.0]), T([math.log(3.0)]))
    assert float(s) == pytest.approx(1.386294, abs=1e-6)


def test_depth_bias_by_hand() -> None:
    # x = 0: 1 / (0.5 + 1e-6) - 1 = 0.999996
    # x = -2: sigmoid = 1 / (1 + e^2) = 0.1192029; 1 / (0.1192029 + 1e-6) - 1 = 7.388986
    out = depth_bias_from_logit(D([0.0, -2.0]))
    assert out.tolist() == pytest.approx([0.999996, 7.388986], abs=1e-6)


@pytest.mark.parametrize(
    'angle_deg, bin_, res_deg',
    [
        (0.0, 0, 0.0),
        (16.0, 1, -14.0),
        (14.0, 0, 14.0),
        (15.0, 1, -15.0),  # a bin edge goes to the upper bin
        (-15.0, 0, -15.0),
        (-16.0, 11, 14.0),
        (180.0, 6, 0.0),
        (-180.0, 6, 0.0),
        (345.0, 0, -15.0),
        (100.0, 3, 10.0),
    ],
)
def test_heading_bins_by_hand(angle_deg: float, bin_: int, res_deg: float) -> None:
    b, r = heading_to_bin(torch.tensor([math.radians(angle_deg)], dtype=torch.float64))
    assert int(b) == bin_
    assert math.degrees(float(r)) == pytest.approx(res_deg, abs=1e-9)


def test_heading_bins_invert() -> None:
    angles = torch.linspace(-math.pi, math.pi - 1e-6, 1001, dtype=torch.float64)
    b, r = heading_to_bin(angles)
    assert int(b.min()) == 0 and int(b.max()) == 11
    assert float(r.abs().max()) <= math.pi / 12 + 1e-12
    assert torch.allclose(bin_to_heading(b, r), angles, atol=1e-12)


def test_unproject_by_hand() -> None:
    # P = [[700, 0, 600, 40], [0, 710, 180, 2], [0, 0, 1, 0.5]]; point X = (2, 1, 20):
    # P X = (1400 + 12000 + 40, 710 + 3600 + 2, 20.5) -> u = 13440 / 20.5, v = 4312 / 20.5
    P = D([[700.0, 0, 600, 40], [0, 710, 180, 2], [0, 0, 1, 0.5]])
    uv = D([[13440 / 20.5, 4312 / 20.5]])
    X = unproject(uv, D([20.0]), P)
    assert X[0].tolist() == pytest.approx([2.0, 1.0, 20.0], abs=1e-9)
    # at depth 1 with P = [K | 0]: (u - cx) / fx, (v - cy) / fy
    P0 = D([[700.0, 0, 600, 0], [0, 710, 180, 0], [0, 0, 1, 0]])
    X = unproject(D([[670.0, 251.0]]), D([1.0]), P0)
    assert X[0].tolist() == pytest.approx([0.1, 0.1, 1.0], abs=1e-12)


def test_laplacian_nll_by_hand() -> None:
    # pred 3, target 1, log Var = ln 4 (sigma = 2): sqrt(2) * 2 / 2 + ln 4 / 2 = 1.414214 + 0.693147
    out = laplacian_aleatoric_nll(T([3.0]), T([1.0]), T([math.log(4.0)]))
    assert float(out) == pytest.approx(2.107360, abs=1e-6)


def test_laplacian_nll_is_the_laplace_log_likelihood() -> None:
    gen = torch.Generator().manual_seed(1)
    pred = torch.randn(50, generator=gen, dtype=torch.float64)
    target = torch.randn(50, generator=gen, dtype=torch.float64) * 3
    s = torch.randn(50, generator=gen, dtype=torch.float64)
    scale = torch.exp(0.5 * s) / math.sqrt(2.0)  # Var = 2 b^2 = exp(s)
    nll = -torch.distributions.Laplace(pred, scale).log_prob(target)
    ours = laplacian_aleatoric_nll(pred, target, s)
    assert torch.allclose(ours + 0.5 * math.log(2.0), nll, atol=1e-12)


def test_laplacian_loss_module_reduces() -> None:
    loss = MoGDELaplacianAleatoricLoss(loss_weight=0.5)
    pred, target, s = T([3.0, 0.0]), T([1.0, 0.0]), T([math.log(4.0), 0.0])
    # (2.107360 + 0) / 2 * 0.5
    assert float(loss(pred, target, s)) == pytest.approx(0.526840, abs=1e-6)
    with pytest.raises(ValueError, match='reduction'):
        MoGDELaplacianAleatoricLoss(reduction='avg')


def test_centernet_radius_by_hand() -> None:
    # h = 10, w = 20, overlap 0.7:
    # r1 = (30 + sqrt(900 - 4 * 200 * 0.3 / 1.7)) / 2 = (30 + 27.5468) / 2 = 28.7734
    # r2 = (60 + sqrt(3600 - 16 * 60)) / 2 = (60 + 51.3809) / 2 = 55.6905
    # r3 = (-42 + sqrt(1764 + 4 * 2.8 * 60)) / 2 = (-42 + 49.3559) / 2 = 3.6779
    assert centernet_gaussian_radius(10.0, 20.0, 0.7) == pytest.approx(3.6779, abs=1e-4)
    # a square box: the same formula, symmetric in h and w
    assert centernet_gaussian_radius(20.0, 10.0, 0.7) == pytest.approx(3.6779, abs=1e-4)
