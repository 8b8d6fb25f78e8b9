"""Tests of the TV super-resolution solver (lagged diffusivity, Vogel & Oman 1996)."""

from __future__ import annotations

import pytest
import torch

from srtorch.operators import upsample_to_hr
from srtorch.solvers import make_operator, super_resolve
from srtorch.solvers.vogel1996 import (
    SIGMA_REF,
    TotalVariationSR,
    grad_fwd,
    grad_fwd_adjoint,
    sr_tv_Vogel1996,
    tv_magnitude,
)
from tests.solvers.conftest import shifts_H, smooth_image


def _psnr(a: torch.Tensor, b: torch.Tensor, border: int) -> float:
    d = (a - b)[..., border:-border, border:-border]
    return float(-10 * torch.log10(d.pow(2).mean()))


def _tv_cost(op, y, x, lam_abs, eps, coupled=True):
    r = y - op.A(x)
    return float(0.5 * (r * r).sum() + lam_abs * tv_magnitude(x, eps, coupled).sum())


class TestGradient:
    def test_adjoint_exact_float64(self, rng):
        for H, W in ((5, 7), (6, 6), (2, 3)):
            x = torch.randn(2, 3, H, W, generator=rng, dtype=torch.float64)
            z = torch.randn(2, 3, 2, H - 1, W - 1, generator=rng, dtype=torch.float64)
            lhs, rhs = (grad_fwd(x) * z).sum(), (x * grad_fwd_adjoint(z)).sum()
            assert abs(float(lhs - rhs)) / float(grad_fwd(x).norm() * z.norm()) < 1e-12

    def test_matches_autograd_adjoint(self, rng):
        x = torch.randn(1, 2, 6, 5, generator=rng, dtype=torch.float64, requires_grad=True)
        z = torch.randn(1, 2, 2, 5, 4, generator=rng, dtype=torch.float64)
        (g,) = torch.autograd.grad((grad_fwd(x) * z).sum(), x)
        torch.testing.assert_close(g, grad_fwd_adjoint(z))

    def test_tv_of_step_edge(self):
        x = torch.zeros(1, 3, 4, 6)
        x[..., 3:] = 1.0
        # coupled colour TV: one jump of sqrt(3) per row of the valid 3x5 grid; channel-wise: 3 jumps of 1
        assert float(tv_magnitude(x, 1e-12, True).sum()) == pytest.approx(3 * 3**0.5, rel=1e-5)
        assert float(tv_magnitude(x, 1e-12, False).sum()) == pytest.approx(9.0, rel=1e-5)


class TestSolver:
    def test_objective_decreases_every_outer_iteration(self, clean_burst, rng):
        x, y, H, F = clean_burst
        y = y + 0.01 * torch.randn(y.shape, generator=rng)
        op = make_operator(H, F, 1.0, tuple(x.shape[-2:]), dtype=x.dtype, device=x.device)
        x0 = upsample_to_hr(y[:, 0], F)
        res = sr_tv_Vogel1996(op, y, x0, lam=0.002, eps=0.005, max_iter=8, tol=0.0)
        c = res.history["cost"] + [res.final_cost]
        assert all(b <= a * (1 + 1e-5) for a, b in zip(c, c[1:])), c
        assert c[-1] < 0.5 * c[0]

    def test_gradient_of_objective_small_at_solution(self, rng):
        """Many outer iterations reach a stationary point of the smoothed-TV objective (float64)."""
        x = smooth_image(rng, 1, 16, 16, torch.float64)
        H = shifts_H(4, rng).double()
        op = make_operator(H, 2, 1.0, (16, 16), dtype=torch.float64, device=x.device)
        y = op.A(x) + 0.01 * torch.randn(op.A(x).shape, generator=rng, dtype=torch.float64)
        lam, eps = 0.01, 0.05
        res = sr_tv_Vogel1996(op, y, upsample_to_hr(y[:, 0], 2), lam=lam, eps=eps, max_iter=60, tol=0.0)
        kap = 4 / 4.0  # N frames / F^2, unit weights
        xs = res.x.detach().clone().requires_grad_(True)
        (g,) = torch.autograd.grad(
            0.5 * (y - op.A(xs)).pow(2).sum() + lam * kap * tv_magnitude(xs, eps).sum(), xs
        )
        x0 = upsample_to_hr(y[:, 0], 2).requires_grad_(True)
        (gi,) = torch.autograd.grad(
            0.5 * (y - op.A(x0)).pow(2).sum() + lam * kap * tv_magnitude(x0, eps).sum(), x0
        )
        assert float(g.norm()) < 1e-3 * float(gi.norm())

    def test_lam_zero_is_least_squares_cg(self, clean_burst):
        from srtorch.solvers import sr_cg

        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, tuple(x.shape[-2:]), dtype=x.dtype, device=x.device)
        x0 = upsample_to_hr(y[:, 0], F)
        a = sr_tv_Vogel1996(op, y, x0, lam=0.0, max_iter=1, inner_iter=6, tol=0.0).x
        b = sr_cg(op, y, x0, max_iter=6, tol=0.0).x
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)

    def test_beats_bicubic_and_preserves_edge(self, rng):
        """A noisy burst of a piecewise-constant scene: TV gains over bicubic and over Tikhonov."""
        x = torch.full((1, 3, 40, 40), 0.2)
        x[..., 12:30, 10:28] = 0.8
        x[:, 0, 20:, 5:] -= 0.1
        H = shifts_H(8, rng)
        op = make_operator(H, 2, 1.0, (40, 40), dtype=x.dtype, device=x.device)
        y = op.A(x) + 0.01 * torch.randn(op.A(x).shape, generator=rng)
        tv = super_resolve(y, H, 2, method="map_tv").x
        tk = super_resolve(y, H, 2, method="map_tikhonov").x
        p0, p_tv, p_tk = (_psnr(v, x, 6) for v in (upsample_to_hr(y[:, 0], 2), tv, tk))
        assert p_tv > p0 + 3.0, (p0, p_tv)
        assert p_tv > p_tk + 0.5, (p_tk, p_tv)

    def test_weights_zero_frame_equals_frame_mask(self, clean_burst):
        x, y, H, F = clean_burst
        w = torch.ones(1, y.shape[1], 1, 1, 1)
        w[:, 2] = 0
        a = super_resolve(y, H, F, method="map_tv", weights=w, max_iter=3).x
        keep = torch.tensor([i != 2 for i in range(y.shape[1])])
        b = super_resolve(y, H, F, method="map_tv", frame_mask=keep, max_iter=3).x
        torch.testing.assert_close(a, b)

    def test_batch_independent(self, clean_burst):
        x, y, H, F = clean_burst
        y2 = torch.cat([y, y.flip(-1)])
        both = super_resolve(y2, H, F, method="map_tv", max_iter=3).x
        one = super_resolve(y[:1], H, F, method="map_tv", max_iter=3).x
        torch.testing.assert_close(both[:1], one, atol=1e-5, rtol=1e-4)

    def test_differentiable(self, rng):
        x = smooth_image(rng, 1, 16, 16, torch.float64)
        H = shifts_H(3, rng).double()
        op = make_operator(H, 2, 1.0, (16, 16), dtype=torch.float64, device=x.device)
        y = op.A(x).detach().requires_grad_(True)
        res = super_resolve(y, H, 2, method="map_tv", max_iter=2, differentiable=True)
        res.x.square().sum().backward()
        assert y.grad is not None and torch.isfinite(y.grad).all()

    def test_module_shell_and_bad_options(self, clean_burst):
        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, tuple(x.shape[-2:]), dtype=x.dtype, device=x.device)
        x0 = upsample_to_hr(y[:, 0], F)
        a = TotalVariationSR(max_iter=2, lam=0.01).forward(op, y, x0).x
        assert torch.equal(a, sr_tv_Vogel1996(op, y, x0, max_iter=2, lam=0.01).x)
        with pytest.raises(ValueError, match="eps must be > 0"):
            sr_tv_Vogel1996(op, y, x0, eps=0.0)
        with pytest.raises(ValueError, match="lam must be >= 0"):
            sr_tv_Vogel1996(op, y, x0, lam=-1.0)
        with pytest.raises(ValueError, match="inner_iter"):
            sr_tv_Vogel1996(op, y, x0, inner_iter=0)
        with pytest.raises(TypeError, match="unknown option"):
            sr_tv_Vogel1996(op, y, x0, T=0.1)

    def test_noise_aware_lam(self, clean_burst, rng):
        x, y, H, F = clean_burst
        y = y + 0.02 * torch.randn(y.shape, generator=rng)
        op = make_operator(H, F, 1.0, tuple(x.shape[-2:]), dtype=x.dtype, device=x.device)
        x0 = upsample_to_hr(y[:, 0], F)
        kw = dict(max_iter=2, tol=0.0)
        a = sr_tv_Vogel1996(op, y, x0, lam=0.002, noise_sigma=0.005, **kw).x
        b = sr_tv_Vogel1996(op, y, x0, lam=0.001, **kw).x
        torch.testing.assert_close(a, b)
        same = sr_tv_Vogel1996(op, y, x0, lam=0.001, noise_sigma=SIGMA_REF, **kw).x
        torch.testing.assert_close(same, b)
        res = sr_tv_Vogel1996(op, y, x0, noise_sigma="auto", **kw)
        assert 0.015 < res.info["noise_sigma"][0] < 0.04  # 0.02 noise on a smooth scene
        with pytest.raises(ValueError, match="noise_sigma"):
            sr_tv_Vogel1996(op, y, x0, noise_sigma="high")
        with pytest.raises(ValueError, match="noise_sigma"):
            sr_tv_Vogel1996(op, y, x0, noise_sigma=-0.1)

    @pytest.mark.cuda
    def test_cuda(self, clean_burst):
        x, y, H, F = clean_burst
        res = super_resolve(y.cuda(), H.cuda(), F, method="map_tv", max_iter=2)
        assert res.x.is_cuda
        cpu = super_resolve(y, H, F, method="map_tv", max_iter=2).x
        torch.testing.assert_close(res.x.cpu(), cpu, atol=1e-4, rtol=1e-4)
