"""Bicubic warp (``interpolation="bicubic"``): exact adjoint, autograd, chunked paths, accuracy."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from srtorch.operators import Warp, burst_operator, gaussian_psf
from srtorch.operators.functional import homography_grid
from srtorch.operators.functional.warp import warp_homography, warp_homography_adjoint
from srtorch.operators.registry import random_test_homographies
from srtorch.testing import check_adjoint, check_adjoint_vjp, check_linearity

SIZES = [(7, 9), (8, 6)]  # odd and even, non-square


def _warp(size, g, out_size=None):
    H = random_test_homographies(3, size, batch=2, dtype=torch.float64, generator=g)
    return Warp(H, size, out_size=out_size, interpolation="bicubic"), (2, 3, *size)


def _burst(size, g, F_=2, border="zero", cfa=None):
    lr = (-(-size[0] // F_), -(-size[1] // F_))
    H = random_test_homographies(4, lr, batch=2, dtype=torch.float64, generator=g)
    psf = gaussian_psf(1.0, 5, dtype=torch.float64)
    op = burst_operator(H, F_, psf, size, cfa, border=border, interpolation="bicubic")
    return op, (2, 3, *size)


MAKERS = {
    "warp": lambda s, g: _warp(s, g),
    "warp_resize": lambda s, g: _warp(s, g, out_size=(s[0] + 1, s[1] - 1)),
    "burst_f2": lambda s, g: _burst(s, g),
    "burst_f3_replicate": lambda s, g: _burst(s, g, 3, "replicate"),
    "burst_f2_cfa": lambda s, g: _burst(s, g, 2, "reflect", "RGGB"),
}


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("name", sorted(MAKERS))
def test_contract_bicubic(name, size):
    op, xs = MAKERS[name](size, torch.Generator().manual_seed(0))
    assert check_adjoint(op, xs, generator=torch.Generator().manual_seed(1)) < 1e-10
    check_adjoint_vjp(op, xs, generator=torch.Generator().manual_seed(2))
    check_linearity(op, xs, generator=torch.Generator().manual_seed(3))


@pytest.mark.parametrize("name", sorted(MAKERS))
def test_gradcheck_bicubic(name):
    g = torch.Generator().manual_seed(0)
    op, xs = MAKERS[name]((5, 6), g)
    x = torch.randn(xs, dtype=torch.float64, generator=g).requires_grad_()
    y = torch.randn(op.A(x.detach()).shape, dtype=torch.float64, generator=g).requires_grad_()
    assert torch.autograd.gradcheck(op.A, (x,), fast_mode=True)
    assert torch.autograd.gradcheck(op.A_adjoint, (y,), fast_mode=True)


def test_matches_grid_sample_bicubic(rng):
    H = random_test_homographies(3, (9, 11), batch=1, dtype=torch.float64, generator=rng)
    x = torch.rand(1, 2, 9, 11, dtype=torch.float64, generator=rng)
    grid = homography_grid(H, (9, 11), (9, 11))
    ref = F.grid_sample(x, grid, mode="bicubic", padding_mode="zeros", align_corners=True)
    got = Warp(H, (9, 11), interpolation="bicubic").A_channel_major(x)
    k = 1  # frame 0 of random_test_homographies may be the identity: compare the others exactly
    torch.testing.assert_close(got[:, :, k:], ref.reshape(1, 2, 3, 9, 11)[:, :, k:], rtol=0, atol=1e-15)


def test_default_is_bilinear_and_bad_name(rng):
    H = random_test_homographies(2, (6, 7), batch=1, dtype=torch.float64, generator=rng)
    x = torch.rand(1, 1, 6, 7, dtype=torch.float64, generator=rng)
    assert Warp(H, (6, 7)).interpolation == "bilinear"
    assert torch.equal(Warp(H, (6, 7)).A(x), Warp(H, (6, 7), interpolation="bilinear").A(x))
    assert not torch.allclose(Warp(H, (6, 7)).A(x), Warp(H, (6, 7), interpolation="bicubic").A(x))
    with pytest.raises(ValueError, match="unknown warp interpolation 'lanczos'"):
        Warp(H, (6, 7), interpolation="lanczos")
    with pytest.raises(ValueError, match="interpolation"):
        warp_homography(x, H, interpolation="cubic")


def test_chunked_paths_match(rng):
    """``A_chunks`` / ``A_adjoint_chunks`` (T frame groups) equal the unchunked maps, bicubic."""
    H = torch.eye(3, dtype=torch.float64).repeat(1, 4, 1, 1)
    H[0, 1:, 0, 2] = torch.tensor([0.3, -0.6, 1.4])
    H[0, 1:, 1, 2] = torch.tensor([-0.45, 0.2, 0.7])
    op = Warp(H, (10, 12), interpolation="bicubic")
    x = torch.rand(1, 3, 10, 12, dtype=torch.float64, generator=rng)
    full = op.A_channel_major(x)[0]  # (C, N, h, w)
    z = op.A_chunks(x, 2)  # (T, C, N / T, h, w)
    torch.testing.assert_close(z.transpose(0, 1).reshape(3, 4, 10, 12), full, rtol=0, atol=0)
    assert torch.equal(full[:, 0], x[0])  # the identity frame is copied
    r = torch.rand(z.shape, dtype=torch.float64, generator=rng)
    lhs = (z * r).sum()
    rhs = (x * op.A_adjoint_chunks(r, 2)).sum()
    assert abs(float(lhs - rhs)) < 1e-12 * float(lhs.abs())
    y = r.transpose(0, 1).reshape(3, 4, 10, 12).transpose(0, 1)[None]  # (1, N, C, h, w)
    torch.testing.assert_close(op.A_adjoint_chunks(r, 2), op.A_adjoint(y), rtol=1e-13, atol=1e-13)
    # the burst operator's fused path (which uses the chunks) agrees with the factors applied in turn
    bop = burst_operator(
        H[0], 2, gaussian_psf(1.0, 5, dtype=torch.float64), (10, 12), coords="hr", interpolation="bicubic"
    )
    ref = bop.down.A(bop.blur.A(bop.warp.A(x)))
    torch.testing.assert_close(bop.A(x), ref, rtol=1e-12, atol=1e-12)


def test_functional_adjoint_bicubic(rng):
    H = random_test_homographies(3, (8, 9), batch=1, dtype=torch.float64, generator=rng)
    x = torch.rand(1, 2, 8, 9, dtype=torch.float64, generator=rng)
    y = torch.rand(1, 3, 2, 8, 9, dtype=torch.float64, generator=rng)
    lhs = (warp_homography(x, H, interpolation="bicubic") * y).sum()
    rhs = (x * warp_homography_adjoint(y, H, (8, 9), interpolation="bicubic")).sum()
    assert abs(float(lhs - rhs)) < 1e-12 * float(lhs.abs())


def test_integer_shift_is_exact():
    """At integer offsets the cubic kernel is 1 at the sample and 0 at the other taps."""
    x = torch.arange(30.0, dtype=torch.float64).reshape(1, 1, 5, 6)
    H = torch.tensor([[[1.0, 0, 1], [0, 1, 0], [0, 0, 1]]], dtype=torch.float64)
    y = Warp(H, (5, 6), interpolation="bicubic").A(x)[0, 0, 0]
    torch.testing.assert_close(y[:, :5], x[0, 0, :, 1:], rtol=0, atol=1e-12)
    assert torch.equal(y[:, 5], torch.zeros(5, dtype=torch.float64))


def test_bicubic_attenuates_less_than_bilinear():
    """The hypothesis of issue 3, with the analytic responses as ground truth.

    At a half-pixel shift a cosine of ``f`` cycles/px is scaled by ``cos(pi f)`` (bilinear:
    -4.9 % at f = 0.1) or by ``2 w(1/2) cos(pi f) + 2 w(3/2) cos(3 pi f)`` with the cubic
    convolution weights of ``a = -0.75`` (``w(1/2) = 0.59375``, ``w(3/2) = -0.09375``: +1.9 %).
    """
    f, W = 0.1, 64
    xs = torch.arange(W, dtype=torch.float64)
    x = torch.cos(2 * math.pi * f * xs).expand(8, W)[None, None].contiguous()
    H = torch.tensor([[[1.0, 0, 0.5], [0, 1, 0], [0, 0, 1]]], dtype=torch.float64)
    truth = torch.cos(2 * math.pi * f * (xs + 0.5))[8:-8]
    gain = {
        "bilinear": math.cos(math.pi * f),
        "bicubic": 2 * 0.59375 * math.cos(math.pi * f) - 2 * 0.09375 * math.cos(3 * math.pi * f),
    }
    for mode, r in gain.items():
        y = Warp(H, (8, W), interpolation=mode).A(x)[0, 0, 0, 4, 8:-8]
        torch.testing.assert_close(y, r * truth, rtol=0, atol=1e-12)
    assert abs(gain["bicubic"] - 1) < 0.5 * abs(gain["bilinear"] - 1)


@pytest.mark.cuda
def test_bicubic_warp_cuda():
    dev = torch.device("cuda")
    g = torch.Generator().manual_seed(0)
    op, xs = _burst((16, 20), g)
    x = torch.rand(xs, dtype=torch.float64, generator=g)
    op_gpu = op.to(dev)
    torch.testing.assert_close(op_gpu.A(x.to(dev)).cpu(), op.A(x), rtol=1e-10, atol=1e-12)
    check_adjoint(op_gpu, xs, device=dev)
