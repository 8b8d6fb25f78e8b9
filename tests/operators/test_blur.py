"""Blur: PSF helper, border modes against torch's padding, fused decimation, gradients."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from srtorch.operators import BORDER_MODES, Blur, gaussian_psf
from srtorch.operators.functional import blur, blur_adjoint, blur_decimate, blur_decimate_adjoint, decimate
from srtorch.testing import check_adjoint


class TestGaussianPsf:
    def test_smoke(self):
        k = gaussian_psf(1.7**0.5, 7)
        assert k.shape == (7, 7)
        assert float(k.sum()) == pytest.approx(1.0)
        torch.testing.assert_close(k, k.T)
        torch.testing.assert_close(k, k.flip(0, 1))

    def test_default_size_and_anisotropic(self):
        assert gaussian_psf(1.0).shape == (7, 7)
        k = gaussian_psf((0.5, 2.0), (3, 9))
        assert k.shape == (3, 9)
        assert float(k[1].std()) < float(k[1].mean()) * 2

    def test_variance(self):
        k = gaussian_psf(1.5, 31, dtype=torch.float64)
        i = torch.arange(31, dtype=torch.float64) - 15
        assert float((k.sum(1) * i**2).sum()) == pytest.approx(1.5**2, rel=1e-6)

    def test_differentiable_in_sigma(self):
        s = torch.tensor(1.2, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: gaussian_psf(t, 5), (s,))

    def test_exception(self):
        with pytest.raises(ValueError, match="sigma must be > 0"):
            gaussian_psf(0.0)


class TestBlur:
    def test_impulse_response_is_psf(self, rng):
        k = torch.rand(5, 3, dtype=torch.float64, generator=rng)
        x = torch.zeros(1, 1, 11, 9, dtype=torch.float64)
        x[0, 0, 5, 4] = 1
        y = blur(x, k)[0, 0]
        torch.testing.assert_close(y[3:8, 3:6], k)

    @pytest.mark.parametrize("mode", ["reflect", "replicate", "circular"])
    @pytest.mark.parametrize("ksize", [(5, 5), (4, 3)])
    def test_border_matches_torch_pad(self, rng, mode, ksize):
        x = torch.rand(2, 3, 8, 7, dtype=torch.float64, generator=rng)
        k = torch.rand(*ksize, dtype=torch.float64, generator=rng)
        kh, kw = ksize
        pads = (kw - 1 - kw // 2, kw // 2, kh - 1 - kh // 2, kh // 2)
        ref = F.conv2d(F.pad(x, pads, mode=mode), k.flip(0, 1).expand(3, 1, kh, kw), groups=3)
        torch.testing.assert_close(blur(x, k, mode), ref)

    @pytest.mark.parametrize("mode", BORDER_MODES)
    def test_kernel_larger_than_image(self, rng, mode):
        # reflect/circular padding wider than the image still has an exact adjoint
        check_adjoint(Blur(torch.rand(9, 9, dtype=torch.float64, generator=rng), mode), (1, 2, 3, 4))

    @pytest.mark.parametrize("mode", BORDER_MODES)
    @pytest.mark.parametrize("F_", [1, 2, 3])
    @pytest.mark.parametrize("size", [(7, 9), (8, 6)])
    def test_fused_decimation(self, rng, mode, F_, size):
        x = torch.rand(2, 4, 3, *size, dtype=torch.float64, generator=rng)
        k = torch.rand(3, 5, 4, dtype=torch.float64, generator=rng)
        y = blur_decimate(x, k, F_, mode)
        torch.testing.assert_close(y, decimate(blur(x, k, mode), F_))
        r = torch.rand(y.shape, dtype=torch.float64, generator=rng)
        lhs = (y * r).sum()
        rhs = (x * blur_decimate_adjoint(r, k, F_, size, mode)).sum()
        assert float((lhs - rhs).abs() / (y.norm() * r.norm())) < 1e-12

    def test_per_channel_kernels(self, rng):
        x = torch.rand(1, 2, 6, 6, dtype=torch.float64, generator=rng)
        k = torch.rand(2, 3, 3, dtype=torch.float64, generator=rng)
        y = blur(x, k)
        torch.testing.assert_close(y[:, 1:], blur(x[:, 1:], k[1]))

    def test_gradcheck_wrt_psf(self, rng):
        x = torch.rand(1, 1, 5, 4, dtype=torch.float64, generator=rng)
        k = torch.rand(3, 3, dtype=torch.float64, generator=rng).requires_grad_()
        assert torch.autograd.gradcheck(lambda t: blur(x, t, "reflect"), (k,))
        assert torch.autograd.gradcheck(lambda t: blur_adjoint(x, t, "replicate"), (k,))

    def test_module_buffers_move(self):
        op = Blur(1.0).to(torch.float64)
        assert op.psf.dtype == torch.float64
        assert op.A(torch.rand(1, 1, 4, 4, dtype=torch.float64)).dtype == torch.float64

    def test_exception(self):
        with pytest.raises(ValueError, match="unknown border mode 'wrap'"):
            Blur(1.0, "wrap")
        with pytest.raises(ValueError, match="psf must have shape"):
            blur(torch.rand(1, 3, 5, 5), torch.rand(2, 3, 3))


class TestSeparableBlurDecimate:
    """The rank-one PSF path (banded 1-D products) is the same map as the convolution."""

    @staticmethod
    def _kernels(rng):
        yield gaussian_psf(1.3, 7, dtype=torch.float64)
        # non-symmetric, even-sized rank-one kernel (origin k // 2 off the centre)
        yield torch.outer(
            torch.rand(4, dtype=torch.float64, generator=rng),
            torch.rand(3, dtype=torch.float64, generator=rng),
        )

    @pytest.mark.parametrize("mode", BORDER_MODES)
    @pytest.mark.parametrize("F_", [1, 2, 3])
    # (160, 120) at F = 2 uses one batch over all planes; the others go plane by plane
    @pytest.mark.parametrize("size", [(160, 120), (131, 97), (12, 5)])
    def test_equals_conv_and_adjoint(self, rng, mode, F_, size):
        x = torch.rand(2, 3, *size, dtype=torch.float64, generator=rng)
        for k in self._kernels(rng):
            y = blur_decimate(x, k, F_, mode, method="separable")
            torch.testing.assert_close(
                y, blur_decimate(x, k, F_, mode, method="conv"), rtol=1e-12, atol=1e-14
            )
            r = torch.rand(y.shape, dtype=torch.float64, generator=rng)
            z = blur_decimate_adjoint(r, k, F_, size, mode, method="separable")
            ref = blur_decimate_adjoint(r, k, F_, size, mode, method="conv")
            torch.testing.assert_close(z, ref, rtol=1e-12, atol=1e-14)
            lhs, rhs = (y * r).sum(), (x * z).sum()
            assert float((lhs - rhs).abs() / (y.norm() * r.norm())) < 1e-13

    def test_interior_blocks_are_batched(self):
        from importlib import import_module

        fb = import_module("srtorch.operators.functional.blur")
        op = fb._band(gaussian_psf(2.0, dtype=torch.float64)[:, 6], 400, 2, "zero", torch.float64, "cpu")
        for plan in (op.fwd_rows, op.adj_rows, op.fwd_cols, op.adj_cols):
            assert plan.ref is not None and plan.k1 - plan.k0 >= 3  # most blocks in one product
            assert len(plan.rest) <= 4

    def test_float32_close_to_conv(self, rng):
        x = torch.rand(1, 4, 3, 64, 80, generator=rng)
        k = gaussian_psf(2.0)
        y = blur_decimate(x, k, 2)  # auto: separable on the CPU
        torch.testing.assert_close(y, blur_decimate(x, k, 2, method="conv"), rtol=1e-5, atol=1e-6)

    def test_auto_falls_back_to_conv(self, rng):
        x = torch.rand(1, 2, 20, 18, dtype=torch.float64, generator=rng)
        k = torch.rand(5, 5, dtype=torch.float64, generator=rng)  # not rank one
        torch.testing.assert_close(blur_decimate(x, k, 2), blur_decimate(x, k, 2, method="conv"))
        # differentiated: the convolution carries the gradient
        g = gaussian_psf(1.0, 5, dtype=torch.float64)
        xg = x.clone().requires_grad_()
        blur_decimate(xg, g, 2).sum().backward()
        assert xg.grad is not None and float(xg.grad.abs().sum()) > 0
        kg = g.clone().requires_grad_()
        assert torch.autograd.gradcheck(lambda t: blur_decimate(x, t, 2), (kg,))

    def test_exceptions(self, rng):
        x = torch.rand(1, 2, 20, 18, dtype=torch.float64, generator=rng)
        with pytest.raises(ValueError, match="rank-one PSF"):
            blur_decimate(x, torch.rand(5, 5, dtype=torch.float64, generator=rng), 2, method="separable")
        with pytest.raises(ValueError, match="unknown blur method 'fft'"):
            blur_decimate(x, gaussian_psf(1.0, 5), 2, method="fft")
        with pytest.raises(ValueError, match="does not differentiate"):
            blur_decimate(x.requires_grad_(), gaussian_psf(1.0, 5), 2, method="separable")


@pytest.mark.cuda
def test_separable_blur_decimate_cuda(rng):
    # "auto" keeps the convolution on the GPU; the banded path also runs there and agrees
    dev = torch.device("cuda")
    x = torch.rand(2, 3, 70, 64, dtype=torch.float64, generator=rng).to(dev)
    k = gaussian_psf(1.5, 9, dtype=torch.float64, device=dev)
    y = blur_decimate(x, k, 2, method="separable")
    assert y.device.type == "cuda"
    torch.testing.assert_close(y, blur_decimate(x, k, 2), rtol=1e-12, atol=1e-14)
    r = torch.rand(y.shape, dtype=torch.float64, device=dev)
    torch.testing.assert_close(
        blur_decimate_adjoint(r, k, 2, (70, 64), method="separable"),
        blur_decimate_adjoint(r, k, 2, (70, 64)),
        rtol=1e-12,
        atol=1e-14,
    )
