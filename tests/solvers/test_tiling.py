"""Tiled super-resolution: seamless blending, agreement with the untiled solve, memory contract."""

from __future__ import annotations

import math

import pytest
import torch

from srtorch.solvers import make_operator, super_resolve, super_resolve_tiled
from srtorch.solvers.tiling import blend_ramp, tile_grid

from .conftest import shifts_H, smooth_image


def test_tile_grid_covers_exactly_once():
    for n, t, h in [(10, 4, 2), (17, 5, 3), (8, 8, 4), (3, 5, 1)]:
        cores = tile_grid(n, t, h)
        covered = torch.zeros(n, dtype=torch.int64)
        for c0, c1, s0, s1 in cores:
            covered[c0:c1] += 1
            assert 0 <= s0 <= c0 < c1 <= s1 <= n
        assert bool((covered == 1).all())


def test_blend_weights_partition_is_continuous():
    """Normalised blend weights are continuous (no seam jumps) and sum to one."""
    n, t, h, F = 40, 10, 4, 2
    acc = torch.zeros(F * n)
    parts = []
    for c0, c1, s0, s1 in tile_grid(n, t, h):
        w = torch.zeros(F * n)
        w[F * s0 : F * s1] = blend_ramp(F * s0, F * s1, F * c0, F * c1, F * h / 2, torch.float64, "cpu")
        acc += w
        parts.append(w)
    assert bool((acc > 0).all())
    norm = torch.stack(parts) / acc
    assert float(norm.diff(dim=1).abs().max()) <= 1.0 / (F * h / 2) + 1e-12


def test_constant_scene_stays_constant():
    burst = torch.full((1, 3, 3, 30, 26), 0.4)
    H = shifts_H(3, torch.Generator().manual_seed(2))
    res = super_resolve_tiled(burst, H, 2, tile=10, halo=6, method="cg", max_iter=4)
    assert res.info["tiles"] == 9
    assert torch.allclose(res.x, torch.full_like(res.x, 0.4), atol=2e-3)


@pytest.mark.parametrize("method", ["cg", "map_huber"])
def test_tiled_matches_untiled(rng, method):
    x = smooth_image(rng, 1, 72, 80)
    H = shifts_H(4, rng)
    op = make_operator(H, 2, 1.0, (72, 80), dtype=x.dtype, device=x.device)
    y = op.A(x)
    full = super_resolve(y, H, 2, method=method, max_iter=4, tile=0)
    tiled = super_resolve(y, H, 2, method=method, max_iter=4, tile=16, halo=10)
    assert tiled.info["tiles"] == 9 and full.info["tiles"] == 1
    b = 8
    d = (full.x - tiled.x)[..., b:-b, b:-b]
    p = 10 * math.log10(1.0 / float((d**2).mean()))
    assert p > 40.0, p  # agreement far above the SR gain (seams would show as large errors)
    err_full = float(((full.x - x)[..., b:-b, b:-b] ** 2).mean())
    err_tiled = float(((tiled.x - x)[..., b:-b, b:-b] ** 2).mean())
    assert err_tiled < 1.1 * err_full


def test_tiled_rejects_autograd(rng):
    y = torch.rand(1, 2, 1, 40, 40, generator=rng)
    with pytest.raises(ValueError, match="tiling"):
        super_resolve(y, torch.eye(3).repeat(2, 1, 1), 2, tile=8, halo=4, differentiable=True)
