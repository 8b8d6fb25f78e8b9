"""``super_resolve(..., interpolation=...)``: the warp kernel is threaded through (default bilinear)."""

from __future__ import annotations

import pytest
import torch

import srtorch.solvers.frontdoor as frontdoor
from srtorch.operators import burst_operator
from srtorch.solvers import super_resolve


def _burst(g, n=4, size=12, interpolation="bicubic", psf_hr=2.0):
    H = torch.eye(3, dtype=torch.float64).repeat(n, 1, 1)
    H[1:, :2, 2] = torch.rand(n - 1, 2, generator=g, dtype=torch.float64) * 2 - 1
    x = torch.rand(1, 1, 2 * size, 2 * size, generator=g, dtype=torch.float64)
    y = burst_operator(H, 2, psf_hr, x.shape[-2:], interpolation=interpolation).A(x)
    return y, H, x


@pytest.fixture
def spy(monkeypatch):
    seen = []
    real = frontdoor.make_operator

    def make(*args, **kw):
        seen.append(kw.get("interpolation", "bilinear"))
        return real(*args, **kw)

    monkeypatch.setattr(frontdoor, "make_operator", make)
    return seen


def test_default_unchanged_and_threaded(spy):
    g = torch.Generator().manual_seed(0)
    y, H, _ = _burst(g)
    a = super_resolve(y, H, 2, method="cg", max_iter=3).x
    b = super_resolve(y, H, 2, method="cg", max_iter=3, interpolation="bilinear").x
    c = super_resolve(y, H, 2, method="cg", max_iter=3, interpolation="bicubic").x
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    assert spy == ["bilinear", "bilinear", "bicubic"]


def test_tiles_get_the_interpolation(spy):
    g = torch.Generator().manual_seed(1)
    y, H, _ = _burst(g, size=20)
    r = super_resolve(y, H, 2, method="cg", max_iter=2, tile=8, halo=4, interpolation="bicubic")
    assert r.info["tiles"] > 1 and r.x.shape == (1, 1, 40, 40)
    assert spy and set(spy) == {"bicubic"}


def test_matching_model_fits_the_data_better():
    """Noise-free frames made with the bicubic model: solving with that model recovers x better."""
    g = torch.Generator().manual_seed(2)
    y, H, x = _burst(g, n=8, psf_hr=1.0)
    res = {}
    for mode in ("bilinear", "bicubic"):
        r = super_resolve(y, H, 2, psf=0.5, method="cg", max_iter=50, tol=0.0, interpolation=mode)
        res[mode] = float((r.x - x)[..., 4:-4, 4:-4].pow(2).mean())
    assert res["bicubic"] < 0.9 * res["bilinear"]  # 0.032 vs 0.039 (seeds 2-4: 17-24 % lower)


def test_bad_interpolation():
    y = torch.rand(1, 2, 1, 8, 8)
    with pytest.raises(
        ValueError, match="unknown warp interpolation 'cubic'; choose one of: bicubic, bilinear"
    ):
        super_resolve(y, torch.eye(3).repeat(2, 1, 1), 2, method="cg", interpolation="cubic")


@pytest.mark.cuda
def test_bicubic_super_resolve_cuda():
    g = torch.Generator().manual_seed(3)
    y, H, _ = _burst(g)
    cpu = super_resolve(y, H, 2, method="cg", max_iter=3, interpolation="bicubic").x
    gpu = super_resolve(y.cuda(), H.cuda(), 2, method="cg", max_iter=3, interpolation="bicubic").x
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=1e-8, atol=1e-10)
