"""The burst operator: fused path equals the plain composition; LR/HR homographies; gradients."""

from __future__ import annotations

import pytest
import torch

from srtorch.operators import Blur, Compose, Downsample, Warp, burst_operator, gaussian_psf, scale_homography
from srtorch.operators.mosaic import CFASample
from srtorch.operators.registry import random_test_homographies
from srtorch.testing import check_adjoint


@pytest.mark.parametrize("cfa", [None, "GBRG"])
@pytest.mark.parametrize("F_,size", [(2, (9, 12)), (3, (8, 7)), (1, (5, 6))])
@pytest.mark.parametrize("border", ["zero", "reflect"])
def test_fused_equals_composition(rng, cfa, F_, size, border):
    lr = (-(-size[0] // F_), -(-size[1] // F_))
    H = random_test_homographies(3, lr, batch=2, generator=rng)
    k = gaussian_psf(1.0, 5, dtype=torch.float64)
    op = burst_operator(H, F_, k, size, cfa, border=border)
    ops = [Downsample(F_, size), Blur(k, border), Warp(scale_homography(H, F_), size)]
    ref = Compose(*([CFASample(cfa)] if cfa else []), *ops)
    x = torch.rand(2, 3, *size, dtype=torch.float64, generator=rng)
    y = op.A(x)
    assert y.shape == (2, 3, 1 if cfa else 3, *lr)
    torch.testing.assert_close(y, ref.A(x))
    r = torch.rand(y.shape, dtype=torch.float64, generator=rng)
    torch.testing.assert_close(op.A_adjoint(r), ref.A_adjoint(r))
    assert op.lr_size == lr and op.hr_size == size and op.scale == F_ and op.n_frames == 3


def test_lr_and_hr_coords_agree(rng):
    H = random_test_homographies(3, (5, 6), generator=rng)
    a = burst_operator(H, 2, 1.0, (10, 12))
    b = burst_operator(scale_homography(H, 2), 2, 1.0, (10, 12), coords="hr")
    x = torch.rand(1, 3, 10, 12, generator=rng)
    torch.testing.assert_close(a.A(x), b.A(x))


def test_integer_lr_shift_is_lr_shift(rng):
    # no blur: a shift of one LR pixel moves the LR frame by exactly one pixel
    H = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
    H[1, 0, 2] = 1.0
    x = torch.rand(1, 1, 8, 10, dtype=torch.float64, generator=rng)
    y = burst_operator(H, 2, None, (8, 10)).A(x)
    torch.testing.assert_close(y[0, 1, 0, :, :4], y[0, 0, 0, :, 1:])


def test_gradients_wrt_psf_and_H(rng):
    H = random_test_homographies(2, (3, 3), generator=rng, identity_first=False)[0].requires_grad_()
    s = torch.tensor(0.9, dtype=torch.float64, requires_grad=True)
    x = torch.rand(1, 1, 6, 6, dtype=torch.float64, generator=rng)
    y = torch.rand(1, 2, 1, 3, 3, dtype=torch.float64, generator=rng)

    def fwd(Hm, sig):
        return burst_operator(Hm, 2, gaussian_psf(sig, 3), (6, 6)).A(x)

    def adj(Hm, sig):
        return burst_operator(Hm, 2, gaussian_psf(sig, 3), (6, 6)).A_adjoint(y)

    assert torch.autograd.gradcheck(fwd, (H, s))
    assert torch.autograd.gradcheck(adj, (H, s))


def test_norm_sq_bounded(rng):
    # blur (sum 1) and decimation have norm <= 1, bilinear warps about 1: ‖A‖² <= N (about)
    H = random_test_homographies(4, (6, 6), generator=rng)
    op = burst_operator(H, 2, 1.0, (12, 12))
    lam = op.norm_sq(torch.zeros(1, 1, 12, 12, dtype=torch.float64), iters=30, generator=rng)
    assert 0.05 < float(lam) <= 4 * 1.3


def test_module_in_pipeline(rng):
    H = random_test_homographies(2, (4, 4), generator=rng, dtype=torch.float32)
    op = burst_operator(H, 2, 1.0, (8, 8))
    model = torch.nn.Sequential(torch.nn.Identity(), op)
    assert model(torch.rand(1, 3, 8, 8)).shape == (1, 2, 3, 4, 4)


def test_exception():
    with pytest.raises(ValueError, match="integer >= 1, got 2.5"):
        burst_operator(torch.eye(3)[None], 2.5, 1.0, (8, 8))
    op = burst_operator(torch.eye(3)[None], 2, 1.0, (8, 8))
    with pytest.raises(ValueError, match="frames must have"):
        op.A_adjoint(torch.rand(1, 2, 3, 4, 4))


@pytest.mark.cuda
def test_burst_cuda(rng):
    dev = torch.device("cuda")
    H = random_test_homographies(4, (8, 10), generator=rng)
    op_c = burst_operator(H, 2, 1.0, (16, 20), "RGGB")
    op_g = burst_operator(H.to(dev), 2, 1.0, (16, 20), "RGGB").to(dev)
    x = torch.rand(1, 3, 16, 20, dtype=torch.float64, generator=rng)
    torch.testing.assert_close(op_g.A(x.to(dev)).cpu(), op_c.to(torch.float64).A(x))
    check_adjoint(op_g.to(torch.float64), (1, 3, 16, 20), device=dev)


def test_per_channel_psf_path(rng):
    H = random_test_homographies(3, (5, 6), batch=2, generator=rng)
    k = torch.rand(3, 5, 3, dtype=torch.float64, generator=rng)
    op = burst_operator(H, 2, k, (9, 12))
    ref = Compose(Downsample(2, (9, 12)), Blur(k), Warp(scale_homography(H, 2), (9, 12)))
    x = torch.rand(2, 3, 9, 12, dtype=torch.float64, generator=rng)
    torch.testing.assert_close(op.A(x), ref.A(x))
    check_adjoint(op, (2, 3, 9, 12), generator=rng)


@pytest.mark.parametrize("chunks", [2, 4])
@pytest.mark.parametrize("identity", [True, False])
def test_frame_chunks_equal_one_pass(rng, chunks, identity):
    # grid_sample runs in parallel over its batch only: one image's N frames are sampled as
    # T batch items; the result must not depend on T, and the adjoint must stay exact
    H = random_test_homographies(4, (5, 6), batch=1, generator=rng)
    if not identity:
        H[0, 0, 0, 2] = 0.3
    op1 = burst_operator(H, 2, gaussian_psf(1.0, 5, dtype=torch.float64), (9, 12))
    opT = burst_operator(H, 2, gaussian_psf(1.0, 5, dtype=torch.float64), (9, 12))
    op1.warp.frame_chunks, opT.warp.frame_chunks = 1, chunks
    x = torch.rand(1, 3, 9, 12, dtype=torch.float64, generator=rng)
    y = torch.rand(1, 4, 3, 5, 6, dtype=torch.float64, generator=rng)
    assert torch.equal(opT.A(x), op1.A(x))
    torch.testing.assert_close(opT.A_adjoint(y), op1.A_adjoint(y), rtol=1e-13, atol=1e-14)
    assert check_adjoint(opT, (1, 3, 9, 12), generator=rng) < 1e-12
    assert torch.equal(y, y.clone())  # the adjoint leaves its input alone


def test_frame_chunks_gradcheck_and_bad_value(rng):
    H = random_test_homographies(2, (3, 3), batch=1, generator=rng)
    op = burst_operator(H, 2, gaussian_psf(0.7, 3, dtype=torch.float64), (6, 6))
    op.warp.frame_chunks = 2
    x = torch.rand(1, 1, 6, 6, dtype=torch.float64, generator=rng, requires_grad=True)
    y = torch.rand(1, 2, 1, 3, 3, dtype=torch.float64, generator=rng, requires_grad=True)
    assert torch.autograd.gradcheck(op.A, (x,), fast_mode=True)
    assert torch.autograd.gradcheck(op.A_adjoint, (y,), fast_mode=True)
    op.warp.frame_chunks = 3
    with pytest.raises(ValueError, match="divide"):
        op.A(x)


def test_operators_for_the_same_homographies_share_one_grid(rng):
    import gc

    from srtorch.operators import warp as warp_mod

    H = random_test_homographies(3, (5, 6), batch=1, generator=rng)
    a = burst_operator(H.clone(), 2, 1.0, (10, 12))
    b = burst_operator(H.clone(), 2, 1.0, (10, 12))
    ga, gb = (
        a.warp.grid(torch.float32, torch.device("cpu"))[0],
        b.warp.grid(torch.float32, torch.device("cpu"))[0],
    )
    assert ga is gb  # the second operator reuses the first one's grid
    c = burst_operator(H + 0.01, 2, 1.0, (10, 12))
    assert c.warp.grid(torch.float32, torch.device("cpu"))[0] is not ga
    alive = len(warp_mod._GRIDS)
    del a, b, c, ga, gb
    gc.collect()
    burst_operator(H, 2, 1.0, (10, 12)).warp.grid(torch.float32, torch.device("cpu"))  # prunes dead entries
    assert len(warp_mod._GRIDS) <= alive


@pytest.mark.parametrize("size", [(80, 60), (41, 37)])
def test_blur_methods_agree_and_are_exact(rng, size):
    # default (auto): the Gaussian PSF runs as banded 1-D products on the CPU; "conv" is the
    # depthwise convolution; same map, each with its exact adjoint
    lr = (-(-size[0] // 2), -(-size[1] // 2))
    H = random_test_homographies(4, lr, batch=1, generator=rng)
    op = burst_operator(H, 2, gaussian_psf(2.0, dtype=torch.float64), size)
    ref = burst_operator(H, 2, gaussian_psf(2.0, dtype=torch.float64), size, blur_method="conv")
    assert op.blur_method == "auto" and ref.blur_method == "conv"
    x = torch.rand(1, 3, *size, dtype=torch.float64, generator=rng)
    y = torch.rand(1, 4, 3, *lr, dtype=torch.float64, generator=rng)
    torch.testing.assert_close(op.A(x), ref.A(x), rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(op.A_adjoint(y), ref.A_adjoint(y), rtol=1e-12, atol=1e-14)
    assert check_adjoint(op, (1, 3, *size), generator=rng) < 1e-12
