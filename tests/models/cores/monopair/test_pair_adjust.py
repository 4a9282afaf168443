"""MonoPair's pair geometry against independent references.

- range-circle pairs on real KITTI labels equal a brute-force circle test (distance of every
  third centre to the circle's centre, in plain Python floats);
- pair offsets equal a hand-written rotation and are invariant to the pair's azimuth;
- the projection Jacobian equals central finite differences on a real KITTI ``P2``;
- the batched least-squares adjustment equals ``numpy.linalg.lstsq`` of the same system,
  written out row by row in numpy;
- on synthetic noisy detections of real KITTI cars with known uncertainties, the adjustment
  brings the locations closer to the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from data_helpers import KITTI_ROOT

from mogde_plugin.datasets.kitti_io import read_calib_file, read_label_file
from mogde_plugin.models.cores.monopair.pair_adjust import (
    adjust_locations,
    azimuth_rotation,
    location_sqrt_information,
    order_pairs,
    pair_azimuth,
    pair_offset_global,
    pair_offset_local,
    projection_jacobian,
    range_circle_pairs,
    upper_pairs,
)

CLASSES = ('Pedestrian', 'Cyclist', 'Car')
LABEL_FILES = sorted((KITTI_ROOT / 'training' / 'label_2').glob('*.txt'))


def _objects(label_file) -> list[dict]:
    return [o for o in read_label_file(label_file) if o['type'] in CLASSES]


def _brute_force_pairs(centres: list[tuple[float, float]], labels: list[int]) -> set:
    """Pairs (i < j) of equal label with no other centre strictly inside their circle."""
    pairs = set()
    n = len(centres)
    for i in range(n):
        for j in range(i + 1, n):
            if labels[i] != labels[j]:
                continue
            mx = (centres[i][0] + centres[j][0]) / 2
            my = (centres[i][1] + centres[j][1]) / 2
            r = math.dist(centres[i], centres[j]) / 2
            if all(math.dist(centres[k], (mx, my)) >= r for k in range(n) if k not in (i, j)):
                pairs.add((i, j))
    return pairs


def test_label_files_found() -> None:
    assert len(LABEL_FILES) >= 6, KITTI_ROOT


@pytest.mark.parametrize('label_file', LABEL_FILES, ids=lambda p: p.stem)
def test_range_circle_pairs_on_real_labels_equal_brute_force(label_file) -> None:
    objs = _objects(label_file)
    centres = [((o['bbox'][0] + o['bbox'][2]) / 2, (o['bbox'][1] + o['bbox'][3]) / 2) for o in objs]
    labels = [CLASSES.index(o['type']) for o in objs]
    expected = _brute_force_pairs(centres, labels)
    adjacency = range_circle_pairs(
        torch.tensor(centres, dtype=torch.float64).reshape(-1, 2), labels=torch.tensor(labels)
    )
    assert torch.equal(adjacency, adjacency.T)
    slots, mask = upper_pairs(adjacency)
    got = {tuple(p) for p in slots[mask].tolist()}
    assert got == expected


def test_range_circle_pairs_hand_examples() -> None:
    # three collinear points: the middle one blocks the outer pair
    line = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert range_circle_pairs(line).nonzero().tolist() == [[0, 1], [1, 0], [1, 2], [2, 1]]
    # an invalid middle point does not block; an invalid point pairs with nobody
    adj = range_circle_pairs(line, valid=torch.tensor([True, False, True]))
    assert adj.nonzero().tolist() == [[0, 2], [2, 0]]
    # a square's centre blocks both diagonals, not the sides
    square = torch.tensor([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0]])
    adj = range_circle_pairs(square)
    assert not adj[0, 2] and not adj[1, 3]
    assert adj[0, 1] and adj[1, 2] and adj[2, 3] and adj[3, 0]
    assert adj[4, :4].all()
    # a batch is evaluated image by image
    batch = torch.stack([line, line.flip(0)])
    assert torch.equal(range_circle_pairs(batch)[0], range_circle_pairs(line))


def test_order_pairs_left_to_right() -> None:
    centres = torch.tensor(
        [[[5.0, 1.0], [2.0, 3.0], [2.0, 0.5]], [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]]
    )
    slots = torch.tensor([[0, 1], [0, 2], [1, 2]])
    got = order_pairs(slots, centres)
    assert got[0].tolist() == [[1, 0], [2, 0], [2, 1]]  # equal u: the smaller v first
    assert got[1].tolist() == slots.tolist()


def test_pair_offset_local_by_hand() -> None:
    ci = torch.tensor([-4.0, 1.6, 20.0], dtype=torch.float64)
    cj = torch.tensor([3.0, 1.5, 26.0], dtype=torch.float64)
    mx, mz = (ci[0] + cj[0]) / 2, (ci[2] + cj[2]) / 2
    th = math.atan2(float(mx), float(mz))
    d = (cj - ci).tolist()
    # R_y(th)^T d: the midpoint's viewing ray becomes the z axis
    expected = [
        math.cos(th) * d[0] - math.sin(th) * d[2],
        d[1],
        math.sin(th) * d[0] + math.cos(th) * d[2],
    ]
    got = pair_offset_local(ci, cj)
    assert got.tolist() == pytest.approx(expected, abs=1e-12)
    assert pair_offset_global(got, pair_azimuth(ci, cj)).tolist() == pytest.approx(d, abs=1e-12)
    # R_y(theta) takes the optical axis to the ray (sin theta, 0, cos theta)
    R = azimuth_rotation(torch.tensor(th, dtype=torch.float64))
    assert (R @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)).tolist() == pytest.approx(
        [math.sin(th), 0.0, math.cos(th)], abs=1e-12
    )


def test_pair_offset_local_invariant_to_azimuth() -> None:
    ci = torch.tensor([-1.0, 1.6, 15.0], dtype=torch.float64)
    cj = torch.tensor([2.5, 1.7, 19.0], dtype=torch.float64)
    ref = pair_offset_local(ci, cj)
    for phi in (-0.6, -0.2, 0.3, 0.7):
        R = azimuth_rotation(torch.tensor(phi, dtype=torch.float64))
        got = pair_offset_local(R @ ci, R @ cj)
        assert torch.allclose(got, ref, atol=1e-12), phi


def _real_p2() -> np.ndarray:
    calib = sorted((KITTI_ROOT / 'training' / 'calib').glob('*.txt'))[0]
    return read_calib_file(calib)['P2']


def test_projection_jacobian_matches_finite_differences() -> None:
    P = torch.from_numpy(_real_p2())
    X = torch.tensor([[3.0, 1.2, 14.0], [-8.0, 1.6, 35.0], [0.5, -0.3, 6.0]], dtype=torch.float64)

    def uvz(x: torch.Tensor) -> torch.Tensor:
        p = x @ P[:, :3].T + P[:, 3]
        return torch.stack([p[:, 0] / p[:, 2], p[:, 1] / p[:, 2], x[:, 2]], dim=-1)

    J = projection_jacobian(P, X)
    eps = 1e-6
    for c in range(3):
        dx = torch.zeros(3, dtype=torch.float64)
        dx[c] = eps
        fd = (uvz(X + dx) - uvz(X - dx)) / (2 * eps)
        assert torch.allclose(J[:, :, c], fd, atol=1e-6), c


def _random_problem(seed: int, B: int = 3, N: int = 5):
    gen = torch.Generator().manual_seed(seed)
    init = torch.randn(B, N, 3, generator=gen, dtype=torch.float64) * 5
    sqrt_info = torch.randn(B, N, 3, 3, generator=gen, dtype=torch.float64) + 3 * torch.eye(
        3, dtype=torch.float64
    )
    slots = torch.triu_indices(N, N, offset=1).T
    Q = len(slots)
    mask = torch.rand(B, Q, generator=gen) < 0.6
    offset = torch.randn(B, Q, 3, generator=gen, dtype=torch.float64)
    log_var = torch.randn(B, Q, 3, generator=gen, dtype=torch.float64)
    theta = torch.rand(B, Q, generator=gen, dtype=torch.float64) - 0.5
    return init, sqrt_info, slots, mask, offset, log_var, theta


def _dense_lstsq(init, sqrt_info, slots, mask, offset, log_var, theta) -> np.ndarray:
    """The same problem as stacked rows ``A X = b`` per image, solved by numpy.linalg.lstsq."""
    init, sqrt_info = init.numpy(), sqrt_info.numpy()
    offset, log_var, theta, mask = offset.numpy(), log_var.numpy(), theta.numpy(), mask.numpy()
    B, N, _ = init.shape
    out = np.zeros_like(init)
    for b in range(B):
        rows, rhs = [], []
        for i in range(N):
            for r in range(3):  # W_i (X_i - X^_i)
                row = np.zeros(3 * N)
                row[3 * i : 3 * i + 3] = sqrt_info[b, i, r]
                rows.append(row)
                rhs.append(sqrt_info[b, i, r] @ init[b, i])
        for q, (i, j) in enumerate(slots.tolist()):
            if not mask[b, q]:
                continue
            c, s = math.cos(theta[b, q]), math.sin(theta[b, q])
            Rt = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # R_y(theta)^T
            for r in range(3):  # w_r (R^T (X_j - X_i) - k)_r
                w = math.exp(-0.5 * log_var[b, q, r])
                row = np.zeros(3 * N)
                row[3 * j : 3 * j + 3] = w * Rt[r]
                row[3 * i : 3 * i + 3] = -w * Rt[r]
                rows.append(row)
                rhs.append(w * offset[b, q, r])
        sol, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
        out[b] = sol.reshape(N, 3)
    return out


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_adjust_locations_equals_dense_lstsq(seed: int) -> None:
    problem = _random_problem(seed)
    got = adjust_locations(*problem)
    expected = _dense_lstsq(*problem)
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-9, atol=1e-9)


def test_adjust_locations_without_pairs_keeps_the_estimates() -> None:
    init, sqrt_info, slots, mask, offset, log_var, theta = _random_problem(3)
    got = adjust_locations(init, sqrt_info, slots, mask & False, offset, log_var, theta)
    assert torch.allclose(got, init, atol=1e-10)
    # one image's pairs do not move another image's objects
    mask[1:] = False
    got = adjust_locations(init, sqrt_info, slots, mask, offset, log_var, theta)
    assert torch.allclose(got[1:], init[1:], atol=1e-10)
    assert not torch.allclose(got[0], init[0], atol=1e-3)


def _real_car_scenes() -> list[torch.Tensor]:
    """Gravity centres of the cars of each real frame with at least 3 cars, ``(N, 3)``."""
    scenes = []
    for path in LABEL_FILES:
        cars = [o for o in read_label_file(path) if o['type'] == 'Car']
        if len(cars) >= 3:
            scenes.append(
                torch.tensor(
                    [
                        [x, y - o['dimensions'][0] / 2, z]
                        for o in cars
                        for x, y, z in [o['location']]
                    ],
                    dtype=torch.float64,
                )
            )
    return scenes


def test_adjustment_reduces_location_error_of_noisy_detections() -> None:
    """Real car layouts, simulated detections: projected centre noise sigma_uv = 1 px, depth
    noise sigma_z = 4 % .. 12 % of the depth, pair offsets with sigma = 0.15 m. The adjusted
    locations are compared with the true ones."""
    P = torch.from_numpy(_real_p2())
    scenes = _real_car_scenes()
    assert scenes, 'no frame with 3 cars'
    gen = torch.Generator().manual_seed(0)
    before, after = [], []
    for trial in range(40):
        truth = scenes[trial % len(scenes)]
        n = len(truth)
        proj = truth @ P[:, :3].T + P[:, 3]
        uv = proj[:, :2] / proj[:, 2:3]
        sigma_uv = torch.ones(n, 2, dtype=torch.float64)
        sigma_z = truth[:, 2] * (0.04 + 0.08 * torch.rand(n, generator=gen, dtype=torch.float64))
        uv_hat = uv + sigma_uv * torch.randn(n, 2, generator=gen, dtype=torch.float64)
        z_hat = truth[:, 2] + sigma_z * torch.randn(n, generator=gen, dtype=torch.float64)
        # back-project the noisy (u, v, z): solve P [X; 1] ~ (u, v, 1) at depth z
        K, t = P[:, :3], P[:, 3]
        w = z_hat + t[2]
        rays = torch.cat([uv_hat, torch.ones(n, 1, dtype=torch.float64)], dim=1) * w[:, None]
        X_hat = torch.linalg.solve(K, (rays - t).T).T
        slots, mask = upper_pairs(range_circle_pairs(uv))
        i, j = slots[:, 0], slots[:, 1]
        sigma_k = 0.15
        k_hat = pair_offset_local(truth[i], truth[j]) + sigma_k * torch.randn(
            len(slots), 3, generator=gen, dtype=torch.float64
        )
        W = location_sqrt_information(P, X_hat, 2 * torch.log(sigma_uv), 2 * torch.log(sigma_z))
        X = adjust_locations(
            X_hat[None],
            W[None],
            slots,
            mask[None],
            k_hat[None],
            torch.full((1, len(slots), 3), 2 * math.log(sigma_k), dtype=torch.float64),
            pair_azimuth(X_hat[i], X_hat[j])[None],
        )[0]
        before.append((X_hat - truth).norm(dim=1))
        after.append((X - truth).norm(dim=1))
    before, after = torch.cat(before), torch.cat(after)
    assert after.mean() < 0.75 * before.mean(), (float(before.mean()), float(after.mean()))
    assert after.median() < before.median()
