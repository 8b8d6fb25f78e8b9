"""Warp: kornia agreement, direction of H, differentiability in H, errors."""

from __future__ import annotations

import kornia
import pytest
import torch

from srtorch.core.checks import ShapeError
from srtorch.operators import Warp, scale_homography
from srtorch.operators.functional import warp_homography, warp_homography_adjoint
from srtorch.operators.registry import random_test_homographies
from srtorch.testing import check_adjoint


def _H(dtype=torch.float64):
    H = torch.eye(3, dtype=dtype).repeat(3, 1, 1)
    H[1] = torch.tensor([[1.02, 0.03, 1.3], [-0.02, 0.99, -0.7], [1e-3, -5e-4, 1]], dtype=dtype)
    H[2] = torch.tensor([[0.98, -0.05, -2.2], [0.04, 1.01, 0.4], [-8e-4, 6e-4, 1]], dtype=dtype)
    return H


class TestWarp:
    @pytest.mark.parametrize("out_size", [(20, 30), (15, 25)])
    def test_matches_kornia(self, rng, out_size):
        x = torch.rand(2, 3, 20, 30, dtype=torch.float64, generator=rng)
        H = _H()
        ours = Warp(H, (20, 30), out_size).A(x)
        assert ours.shape == (2, 3, 3, *out_size)
        for k in range(3):
            Hinv = torch.linalg.inv(H[k]).expand(2, 3, 3)
            ref = kornia.geometry.transform.warp_perspective(x, Hinv, out_size, align_corners=True)
            torch.testing.assert_close(ours[:, k], ref, rtol=0, atol=1e-12)

    def test_direction_of_H(self):
        # frame(p) = ref(H p): a translation by +1 in x reads the pixel to the right
        x = torch.arange(20.0).reshape(1, 1, 4, 5)
        H = torch.eye(3)[None].clone()
        H[0, 0, 2] = 1.0
        f = warp_homography(x, H)[0, 0, 0]
        assert torch.equal(f[:, :4], x[0, 0, :, 1:])
        assert torch.equal(f[:, 4], torch.zeros(4))

    def test_subpixel_bilinear(self):
        x = torch.tensor([[[[0.0, 1.0, 2.0], [10.0, 11.0, 12.0]]]], dtype=torch.float64)
        H = torch.eye(3, dtype=torch.float64)[None].clone()
        H[0, 0, 2], H[0, 1, 2] = 0.25, 0.5
        f = warp_homography(x, H)[0, 0, 0]
        assert f[0, 0] == pytest.approx(0.25 + 5.0)
        # row 1 reads y = 1.5: half of it outside (zero)
        assert f[1, 0] == pytest.approx(0.5 * (10.25))

    def test_shared_and_batched_H(self, rng):
        x = torch.rand(2, 1, 6, 7, generator=rng, dtype=torch.float64)
        H = _H()
        a = warp_homography(x, H)
        b = warp_homography(x, H.expand(2, 3, 3, 3))
        torch.testing.assert_close(a, b)

    def test_adjoint_exact_large_motion(self, rng):
        H = _H()
        H[1, 0, 2] = 4.7  # a frame half outside
        check_adjoint(Warp(H, (9, 8), (7, 11)), (2, 2, 9, 8), generator=rng)

    def test_gradcheck_wrt_H(self, rng):
        H0 = random_test_homographies(2, (4, 5), generator=rng, identity_first=False)[0]
        x = torch.rand(1, 1, 4, 5, dtype=torch.float64, generator=rng)
        y = torch.rand(1, 2, 1, 4, 5, dtype=torch.float64, generator=rng)
        Hp = H0.clone().requires_grad_()
        assert torch.autograd.gradcheck(lambda H: warp_homography(x, H), (Hp,))
        assert torch.autograd.gradcheck(lambda H: warp_homography_adjoint(y, H, (4, 5)), (Hp,))

    def test_scale_homography(self):
        H = torch.tensor([[1.0, 0.1, 0.5], [0.0, 1.0, -0.25], [0.01, 0.0, 1.0]], dtype=torch.float64)
        # the standard grid: LR pixel p is centred on HR coordinate 3 p + 1
        T = torch.tensor([[3.0, 0.0, 1.0], [0.0, 3.0, 1.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        Hh = T @ H @ torch.linalg.inv(T)
        torch.testing.assert_close(scale_homography(H, 3), Hh / Hh[2, 2])
        p = torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64)
        q_lr = H @ p
        q_hr = scale_homography(H, 3) @ (T @ p)
        torch.testing.assert_close(q_hr[:2] / q_hr[2], 3 * q_lr[:2] / q_lr[2] + 1)
        assert scale_homography(H, 3)[2, 2] == 1

    def test_dtype_device_follow(self):
        H = _H(torch.float32)
        y = Warp(H, (5, 6)).A(torch.rand(1, 2, 5, 6))
        assert y.dtype == torch.float32

    def test_exception(self):
        with pytest.raises(ShapeError, match="at least 2x2"):
            warp_homography(torch.rand(1, 1, 1, 5), torch.eye(3)[None])
        with pytest.raises(ShapeError, match="H_ref_src"):
            Warp(torch.eye(3), (4, 4))
        with pytest.raises(ShapeError, match="x must have"):
            Warp(torch.eye(3)[None], (4, 4)).A(torch.rand(1, 1, 5, 4))


@pytest.mark.cuda
def test_warp_cuda():
    dev = torch.device("cuda")
    x = torch.rand(1, 3, 16, 20, dtype=torch.float64, device=dev)
    H = _H().to(dev)
    op = Warp(H, (16, 20))
    y = op.A(x)
    assert y.device.type == "cuda"
    torch.testing.assert_close(y.cpu(), Warp(H.cpu(), (16, 20)).A(x.cpu()))
    check_adjoint(op, (1, 3, 16, 20), device=dev)


class TestIdentityFrames:
    def test_identity_frame_is_copied_exactly(self, rng):
        x = torch.rand(1, 3, 37, 53, generator=rng)  # float32: resampling would not be exact
        H = torch.eye(3).repeat(2, 1, 1)
        H[1, 0, 2] = 0.3
        op = Warp(H, (37, 53))
        y = op.A(x)
        assert torch.equal(y[0, 0], x[0])
        r = torch.rand(y.shape, generator=rng)
        z = op.A_adjoint(r)
        # the adjoint of the copied frame is the frame itself
        r2 = r.clone()
        r2[:, 1] = 0
        assert torch.equal(op.A_adjoint(r2), r[:, 0])
        assert z.shape == x.shape

    def test_gradient_wrt_H_at_identity_flows(self, rng):
        H = torch.eye(3, dtype=torch.float64)[None].clone().requires_grad_()
        yy, xx = torch.meshgrid(torch.arange(6.0), torch.arange(7.0), indexing="ij")
        x = (0.1 * xx + 0.05 * yy**2).double()[None, None]
        warp_homography(x, H).sum().backward()
        assert float(H.grad[0, 0, 2].abs()) > 0  # d/dtx of sum(x(p + t)) is the x-gradient


def test_float32_H_with_float64_image_keeps_precision(rng):
    H = _H(torch.float32)
    x = torch.rand(1, 2, 30, 40, dtype=torch.float64, generator=rng)
    a = Warp(H, (30, 40)).A(x)
    b = Warp(H.double(), (30, 40)).A(x)
    assert a.dtype == torch.float64
    torch.testing.assert_close(a, b, rtol=0, atol=1e-13)


def _grid_by_product(H: torch.Tensor, in_size, out_size) -> torch.Tensor:
    """The grid as the points x matrix product (the construction homography_grid replaced)."""
    (Hh, Wh), (h, w) = in_size, out_size
    Nrm = torch.tensor([[2.0 / (Wh - 1), 0, -1], [0, 2.0 / (Hh - 1), -1], [0, 0, 1]], dtype=H.dtype)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=H.dtype), torch.arange(w, dtype=H.dtype), indexing="ij")
    pts = torch.stack([xs, ys, torch.ones_like(xs)], -1).reshape(-1, 3)
    q = torch.matmul(pts, (Nrm @ H).transpose(-1, -2))
    return (q[..., :2] / q[..., 2:]).reshape(H.shape[0], H.shape[1] * h, w, 2)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [1, 3])
def test_homography_grid_matches_the_point_product(dtype, batch):
    from srtorch.operators.functional.warp import homography_grid

    g = torch.Generator().manual_seed(batch)
    H = torch.eye(3, dtype=torch.float64).repeat(batch, 4, 1, 1)
    H[..., :2, 2] = torch.rand(batch, 4, 2, generator=g, dtype=torch.float64) * 6 - 3
    H[..., :2, :2] += 0.01 * torch.randn(batch, 4, 2, 2, generator=g, dtype=torch.float64)
    H[:, 1:, 2, :2] = 1e-4 * torch.randn(batch, 3, 2, generator=g, dtype=torch.float64)  # frame 0 affine
    H = H.to(dtype)
    out = homography_grid(H, (310, 120), (300, 100))  # in bands of rows: (1 << 16) // (4 B 100) < 300
    ref = _grid_by_product(H, (310, 120), (300, 100))
    assert out.shape == (batch, 4 * 300, 100, 2) and out.dtype == dtype
    assert torch.allclose(out, ref, rtol=0, atol=8 * torch.finfo(dtype).eps)
    Hg = H.detach().clone().requires_grad_(True)  # the autograd path: same values, gradient flows
    gg = homography_grid(Hg, (310, 120), (300, 100))
    assert torch.allclose(gg.detach(), out, rtol=0, atol=8 * torch.finfo(dtype).eps)
    gg.square().sum().backward()
    assert bool(torch.isfinite(Hg.grad).all()) and float(Hg.grad.abs().sum()) > 0
