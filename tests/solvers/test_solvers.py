"""Solvers: exact dense solutions, monotone costs, PSNR gains, autograd, contracts and errors."""

from __future__ import annotations

import math

import pytest
import torch

from srtorch.core.checks import ShapeError
from srtorch.operators import upsample_to_hr
from srtorch.operators.priors import PairDifferences
from srtorch.solvers import (
    MAPSR,
    POCSSR,
    SOLVERS,
    BilateralTVSR,
    ConjugateGradientSR,
    IteratedBackProjectionSR,
    SteepestDescentSR,
    coverage_mask,
    make_operator,
    sr_backprojection_Irani1991,
    sr_btv_Farsiu2004,
    sr_cg,
    sr_map,
    sr_pocs,
    sr_steepest_descent_Gevrekci2009,
    super_resolve,
)
from srtorch.solvers._loop import kappa
from srtorch.solvers.map_priors import CliqueOperator, gmrf_cliques, huber, laplacian_clique

from .conftest import shifts_H, smooth_image

METHODS = sorted(SOLVERS)


def _psnr(a: torch.Tensor, b: torch.Tensor, border: int) -> float:
    a, b = a[..., border:-border, border:-border], b[..., border:-border, border:-border]
    return 10 * math.log10(1.0 / float(((a.clamp(0, 1) - b) ** 2).mean()))


class TestCG:
    def test_exact_dense_solution(self, dense_problem):
        op, M, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        res = sr_cg(op, y, x0, max_iter=60, tol=0.0)
        x_ls = torch.linalg.solve(M.T @ M, M.T @ y.reshape(-1))
        assert torch.allclose(res.x.reshape(-1), x_ls, atol=1e-8, rtol=1e-8)
        assert res.info["rel_residual"][-1] < 1e-8

    def test_weighted_dense_solution(self, dense_problem, rng):
        op, M, _, y = dense_problem
        w = torch.rand(1, *op.y_shape, generator=rng, dtype=torch.float64) + 0.1
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        res = sr_cg(op, y, x0, weights=w, max_iter=60, tol=0.0)
        Wd = w.reshape(-1)
        x_ls = torch.linalg.solve(M.T @ (Wd[:, None] * M), M.T @ (Wd * y.reshape(-1)))
        assert torch.allclose(res.x.reshape(-1), x_ls, atol=1e-8)

    def test_cost_decreases(self, dense_problem):
        op, _, _, y = dense_problem
        res = sr_cg(op, y, torch.zeros(1, *op.x_shape, dtype=torch.float64), max_iter=10, tol=0.0)
        c = res.history["cost"]
        assert all(b <= a + 1e-12 for a, b in zip(c, c[1:]))

    def test_module_shell(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        a = ConjugateGradientSR(max_iter=5).forward(op, y, x0).x
        assert torch.equal(a, sr_cg(op, y, x0, max_iter=5).x)


def test_lagged_cg_fixed_weights_reaches_the_regularised_minimiser(dense_problem):
    """With weights that do not change, the outer loop is restarted CG on one quadratic problem:
    it must reach that problem's exact minimiser and record a non-increasing objective."""
    from srtorch.solvers._loop import Loop
    from srtorch.solvers.cg import QuadraticTerm, lagged_cg

    op, M, _, y = dense_problem
    x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
    mu = torch.tensor([0.05], dtype=torch.float64)
    term = QuadraticTerm(mu, lambda x: x, lambda z: z)
    seen = []

    def term_at(x, state):
        seen.append(sorted(state))
        return term

    def cost(x, Ax):
        return 0.5 * (y - Ax).square().sum() + 0.5 * mu * x.square().sum()

    from srtorch.objectives import Problem

    problem = Problem(op, y)
    res = lagged_cg(problem, x0, Loop("t", max_iter=40, tol=0.0), 3, cost=cost, term_at=term_at)
    n = M.shape[1]
    x_map = torch.linalg.solve(M.T @ M + 0.05 * torch.eye(n, dtype=M.dtype), M.T @ y.reshape(-1))
    assert torch.allclose(res.x.reshape(-1), x_map, atol=1e-9, rtol=1e-9)
    c = res.history["cost"]
    assert len(c) == 40 and all(b <= a + 1e-12 for a, b in zip(c, c[1:]))
    assert seen[0] == ["AtWAx", "Ax"] and len(seen) == 40  # H x and Hᵀ W H x carried from the start


class TestCFA:
    def test_bayer_burst_operator(self, rng):
        """Solvers accept an operator whose frames have other channels than x (CFA: 3 -> 1)."""
        from srtorch.operators import burst_operator, gaussian_psf

        x = smooth_image(rng, 3, 32, 32)
        H = shifts_H(6, rng)
        op = burst_operator(H, 2, gaussian_psf(1.0), (32, 32), cfa="RGGB")
        y = op.A(x)
        assert y.shape == (1, 6, 1, 16, 16)
        x0 = torch.full_like(x, 0.5)
        res = sr_map(op, y, x0, prior="tikhonov", max_iter=15)
        assert res.x.shape == x.shape
        assert _psnr(res.x, x, 4) > _psnr(x0, x, 4) + 5


class TestMAP:
    @pytest.mark.parametrize(
        ("prior", "operator"),
        # the one GMRF (session 6): every pixel pair inside the image, PairDifferences
        [("tikhonov", lambda: CliqueOperator(laplacian_clique())), ("gmrf", PairDifferences)],
        ids=["tikhonov", "gmrf"],
    )
    def test_quadratic_prior_dense(self, dense_problem, prior, operator):
        op, M, _, y = dense_problem
        lam = 0.3
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        res = sr_map(op, y, x0, prior=prior, lam=lam, max_iter=100, tol=0.0)
        L = operator()
        n = M.shape[1]
        basis = torch.eye(n, dtype=torch.float64).reshape(n, *op.x_shape)
        Ld = L.A(basis).reshape(n, -1).T  # dense L
        mu = float(lam * kappa(y, None, 20 / 12))
        x_map = torch.linalg.solve(M.T @ M + mu * Ld.T @ Ld, M.T @ y.reshape(-1))
        assert torch.allclose(res.x.reshape(-1), x_map, atol=1e-7)

    def test_clique_adjoint_exact(self, rng):
        for k in (laplacian_clique(), gmrf_cliques()):
            L = CliqueOperator(k)
            x = torch.randn(2, 3, 7, 6, generator=rng, dtype=torch.float64)
            z = torch.randn(L.apply(x).shape, generator=rng, dtype=torch.float64)
            lhs, rhs = (L.apply(x) * z).sum(), (x * L.adjoint(z)).sum()
            assert abs(float(lhs - rhs)) / float(L.apply(x).norm() * z.norm()) < 1e-12

    def test_huber_function(self):
        d = torch.tensor([-3.0, -0.5, 0.0, 0.5, 3.0])
        assert torch.allclose(huber(d, 1.0), torch.tensor([5.0, 0.25, 0.0, 0.25, 5.0]))

    def test_huber_irls_monotone(self, clean_burst):
        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, x.shape[-2:], dtype=x.dtype, device=x.device)
        x0 = upsample_to_hr(y[:, 0], F)
        res = sr_map(op, y, x0, prior="huber", lam=0.05, T=0.01, max_iter=5, tol=0.0)
        c = res.history["cost"] + [res.final_cost]
        assert all(b <= a * (1 + 1e-5) for a, b in zip(c, c[1:])), c
        assert c[-1] < c[0]

    def test_unknown_prior(self, dense_problem):
        op, _, _, y = dense_problem
        with pytest.raises(ValueError, match="choose one of: gmrf, huber, tikhonov"):
            sr_map(op, y, torch.zeros(1, *op.x_shape, dtype=torch.float64), prior="tv")

    def test_module_shell(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        a = MAPSR("gmrf", lam=0.1, max_iter=4).forward(op, y, x0).x
        assert torch.equal(a, sr_map(op, y, x0, prior="gmrf", lam=0.1, max_iter=4).x)


class TestSteepestDescent:
    def test_cost_decreases_every_step(self, clean_burst):
        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, x.shape[-2:], dtype=x.dtype, device=x.device)
        res = sr_steepest_descent_Gevrekci2009(op, y, upsample_to_hr(y[:, 0], F), max_iter=8, tol=0.0)
        c = res.history["cost"] + [res.final_cost]
        assert all(b < a for a, b in zip(c, c[1:])), c

    def test_exact_line_search_dense(self, dense_problem, rng):
        """γ of eq. 3.10 minimises the cost along Φ: nearby steps are worse."""
        op, M, _, y = dense_problem
        w = torch.rand(1, *op.y_shape, generator=rng, dtype=torch.float64)
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        res = sr_steepest_descent_Gevrekci2009(op, y, x0, weights=w, max_iter=1, tol=0.0)
        gamma = res.history["step"][0]
        phi = op.A_adjoint(w * (y - op.A(x0)))

        def cost(g):
            r = y - op.A(x0 + g * phi)
            return float(0.5 * (w * r * r).sum())

        assert cost(gamma) < cost(0.95 * gamma) and cost(gamma) < cost(1.05 * gamma)
        assert math.isclose(res.final_cost, cost(gamma), rel_tol=1e-10)

    def test_module_shell(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        a = SteepestDescentSR(max_iter=3).forward(op, y, x0).x
        assert torch.equal(a, sr_steepest_descent_Gevrekci2009(op, y, x0, max_iter=3).x)


class TestIBP:
    def test_residual_shrinks(self, clean_burst):
        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, x.shape[-2:], dtype=x.dtype, device=x.device)
        res = sr_backprojection_Irani1991(op, y, upsample_to_hr(y[:, 0], F), max_iter=8, tol=0.0)
        c = res.history["cost"]
        assert all(b < a for a, b in zip(c, c[1:])), c

    def test_guard_caps_divergent_step(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        res = sr_backprojection_Irani1991(op, y, x0, beta=1e6, max_iter=20, tol=0.0)
        assert torch.isfinite(res.x).all()
        c = res.history["cost"]
        assert c[-1] < c[0]

    def test_module_shell(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        a = IteratedBackProjectionSR(max_iter=3).forward(op, y, x0).x
        assert torch.equal(a, sr_backprojection_Irani1991(op, y, x0, max_iter=3).x)


class TestPOCS:
    def test_reaches_data_consistency_set(self, dense_problem):
        op, M, x_true, _ = dense_problem
        y = op.A(x_true)  # feasible: x_true is in every set
        x0 = torch.zeros_like(x_true)
        res = sr_pocs(op, y, x0, T=0.01, max_iter=3000, tol=0.0, bounds=(0.0, 1.0))
        r = (y - op.A(res.x)).abs()
        assert float(r.max()) < 0.011
        assert res.history["cost"][-1] < 1e-3 * res.history["cost"][0]
        assert float(res.x.min()) >= 0.0 and float(res.x.max()) <= 1.0

    def test_estimated_bound(self, clean_burst):
        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, x.shape[-2:], dtype=x.dtype, device=x.device)
        g = torch.Generator().manual_seed(3)
        yn = y + 0.02 * torch.randn(y.shape, generator=g)
        res = sr_pocs(op, yn, upsample_to_hr(yn[:, 0], F), max_iter=1)
        assert 0.01 < res.info["T"] < 0.04

    def test_module_shell(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        a = POCSSR(T=0.01, max_iter=3).forward(op, y, x0).x
        assert torch.equal(a, sr_pocs(op, y, x0, T=0.01, max_iter=3).x)


class TestBTV:
    def test_cost_decreases(self, clean_burst):
        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, x.shape[-2:], dtype=x.dtype, device=x.device)
        res = sr_btv_Farsiu2004(op, y, upsample_to_hr(y[:, 0], F), max_iter=10, beta=0.003)
        assert res.final_cost < res.history["cost"][0]

    def test_bad_parameters(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        with pytest.raises(ValueError, match="alpha"):
            sr_btv_Farsiu2004(op, y, x0, alpha=1.5)
        with pytest.raises(ValueError, match="beta"):
            sr_btv_Farsiu2004(op, y, x0, beta=0.0)

    def test_module_shell(self, dense_problem):
        op, _, _, y = dense_problem
        x0 = torch.zeros(1, *op.x_shape, dtype=torch.float64)
        a = BilateralTVSR(max_iter=3, P=1).forward(op, y, x0).x
        assert torch.equal(a, sr_btv_Farsiu2004(op, y, x0, max_iter=3, P=1).x)
        with pytest.raises(ShapeError, match="smaller than the prior's 5x5 clique window"):
            sr_btv_Farsiu2004(op, y, x0, P=2)


class TestSuperResolve:
    @pytest.mark.parametrize("method", METHODS)
    def test_improves_psnr_noise_free(self, clean_burst, method):
        x, y, H, F = clean_burst
        x0 = upsample_to_hr(y[:, 0], F)
        res = super_resolve(y, H, F, method=method)
        assert res.x.shape == x.shape and res.x.dtype == x.dtype
        p0, p1 = _psnr(x0, x, 6), _psnr(res.x, x, 6)
        assert p1 > p0 + 1.0, (method, p0, p1)

    @pytest.mark.parametrize("method", METHODS)
    def test_gradient_flows_to_frames(self, method, rng):
        x = smooth_image(rng, 1, 16, 16, torch.float64)
        H = shifts_H(3, rng).double()
        op = make_operator(H, 2, 1.0, (16, 16), dtype=torch.float64, device=x.device)
        y = op.A(x).detach().requires_grad_(True)
        res = super_resolve(y, H, 2, method=method, max_iter=2, differentiable=True)
        assert res.x.requires_grad
        res.x.square().sum().backward()
        assert y.grad is not None and torch.isfinite(y.grad).all() and float(y.grad.abs().sum()) > 0

    def test_no_grad_fast_path(self, clean_burst):
        x, y, H, F = clean_burst
        res = super_resolve(y.clone().requires_grad_(True), H, F, method="cg", max_iter=2)
        assert not res.x.requires_grad

    def test_history_and_stopping(self, clean_burst):
        x, y, H, F = clean_burst
        res = super_resolve(y, H, F, method="cg", max_iter=50, tol=1e-2)
        assert res.converged and res.stop_reason == "rel_change" and res.iterations < 50
        assert len(res.history["cost"]) == len(res.history["step"]) == res.iterations
        assert res.history["rel_change"][-1] < 1e-2
        d = res.to_dict()
        assert d["method"] == "cg" and d["iterations"] == res.iterations

    def test_callback_stops(self, clean_burst):
        x, y, H, F = clean_burst
        seen = []
        res = super_resolve(
            y, H, F, method="sd", max_iter=10, callback=lambda k, xk, info: seen.append(k) or k >= 3
        )
        assert res.stop_reason == "callback" and res.iterations == 3 and seen == [1, 2, 3]

    def test_single_frame_is_deblurring(self, clean_burst):
        x, y, H, F = clean_burst
        res = super_resolve(y[:, :1], H[:1], F, method="cg", max_iter=5)
        assert res.x.shape == x.shape and torch.isfinite(res.x).all()

    def test_failed_frame_excluded(self, clean_burst):
        x, y, H, F = clean_burst
        bad = y.clone()
        bad[:, 2] = torch.rand(bad[:, 2].shape, generator=torch.Generator().manual_seed(1))
        keep = torch.tensor([True, True, False, True, True, True])
        a = super_resolve(bad, H, F, method="cg", max_iter=5, frame_mask=keep).x
        b = super_resolve(y[:, keep], H[keep], F, method="cg", max_iter=5).x
        assert torch.allclose(a, b, atol=1e-5)

    def test_weights_zero_frame_equals_mask(self, clean_burst):
        x, y, H, F = clean_burst
        w = torch.ones(1, 6, 1, 1, 1)
        w[:, 4] = 0
        a = super_resolve(y, H, F, method="sd", max_iter=3, weights=w).x
        b = super_resolve(y, H, F, method="sd", max_iter=3, frame_mask=w[0, :, 0, 0, 0] > 0).x
        assert torch.allclose(a, b)

    def test_batch_independent(self, clean_burst):
        x, y, H, F = clean_burst
        y2 = torch.cat([y, y.flip(-1)])
        res = super_resolve(y2, H, F, method="sd", max_iter=3)
        one = super_resolve(y, H, F, method="sd", max_iter=3)
        assert torch.allclose(res.x[:1], one.x, atol=1e-5)

    def test_float64(self, clean_burst):
        x, y, H, F = clean_burst
        res = super_resolve(y.double(), H.double(), F, method="cg", max_iter=2)
        assert res.x.dtype == torch.float64

    def test_unknown_method_lists_choices(self, clean_burst):
        _, y, H, F = clean_burst
        with pytest.raises(ValueError, match="unknown SR method 'nope'; choose one of: btv, cg, ibp"):
            super_resolve(y, H, F, method="nope")

    def test_unknown_option_raises(self, clean_burst):
        _, y, H, F = clean_burst
        with pytest.raises(TypeError, match="unknown option.*lamda"):
            super_resolve(y, H, F, method="map_huber", lamda=0.1)
        with pytest.raises(TypeError, match="unknown option"):
            super_resolve(y, H, F, method="cg", T=0.1)

    def test_shape_errors(self, clean_burst):
        _, y, H, F = clean_burst
        with pytest.raises(ShapeError, match=r"burst must have shape \(B, N, C, h, w\)"):
            super_resolve(y[0], H, F)
        with pytest.raises(ShapeError, match="H_ref_src"):
            super_resolve(y, H[:3], F)
        with pytest.raises(ShapeError, match="weights"):
            super_resolve(y, H, F, weights=torch.ones(1, 6, 3, 7, 7))
        with pytest.raises(ValueError, match="reference"):
            super_resolve(y, H, F, reference=6)
        with pytest.raises(ValueError, match="drops the reference"):
            super_resolve(y, H, F, frame_mask=torch.tensor([False] + [True] * 5))

    def test_nan_error(self, clean_burst):
        _, y, H, F = clean_burst
        bad = y.clone()
        bad[0, 1, 0, 2, 2] = float("nan")
        with pytest.raises(ValueError, match="burst holds 1 NaN"):
            super_resolve(bad, H, F)

    def test_huge_output_refused(self, clean_burst):
        _, y, H, _ = clean_burst
        with pytest.raises(ValueError, match="output too large"):
            super_resolve(y, H, 10**5)

    def test_bad_scale(self, clean_burst):
        _, y, H, _ = clean_burst
        with pytest.raises(ValueError):
            super_resolve(y, H, 0)

    def test_coverage_mask_excludes_outside(self):
        H = torch.eye(3).repeat(2, 1, 1)
        H[1, 0, 2] = 3.0  # frame 1 sees 3 LR px to the right of the reference
        m = coverage_mask(H, (10, 10), (20, 20), 2, margin=1.0)
        assert m[0, 0].sum() > m[0, 1].sum()
        assert m[0, 1, 0, :, 7:].sum() == 0  # those columns map beyond the reference

    def test_coverage_mask_cache(self):
        """A robust solve asks for the same mask every round: a cached mask, never the cache's own tensor."""
        import srtorch.solvers.frontdoor as fd

        H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        H[1:, :2, 2] = torch.tensor([[0.4, -1.3], [2.2, 0.7]], dtype=torch.float64)
        H[2, 2, 0] = 1e-3  # projective
        fd._COVERAGE.clear()
        m1 = coverage_mask(H, (12, 14), (24, 28), 2, margin=2.0)
        m1.zero_()  # the caller's copy
        m2 = coverage_mask(H, (12, 14), (24, 28), 2, margin=2.0)
        assert len(fd._COVERAGE) == 1 and m2.dtype == torch.float64 and float(m2.sum()) > 0
        fd._COVERAGE.clear()
        assert torch.equal(m2, coverage_mask(H, (12, 14), (24, 28), 2, margin=2.0))
        for args in (((12, 14), (24, 28), 2, 3.0), ((12, 14), (36, 42), 3, 2.0)):
            coverage_mask(H, *args)
        coverage_mask(H.float(), (12, 14), (24, 28), 2, margin=2.0)
        assert len(fd._COVERAGE) == 4
        H2 = H.clone()
        H2[1, 0, 2] += 1.0
        assert not torch.equal(coverage_mask(H2, (12, 14), (24, 28), 2, 2.0), m2)

    def test_scale_one_is_multiframe_deblurring(self, clean_burst):
        x, y, H, F = clean_burst
        yy = torch.nn.functional.avg_pool2d(x, 1)[:, None].repeat(1, 2, 1, 1, 1)
        res = super_resolve(yy, torch.eye(3).repeat(2, 1, 1), 1, psf=None, method="cg", max_iter=3)
        assert torch.allclose(res.x[..., 2:-2, 2:-2], x[..., 2:-2, 2:-2], atol=1e-5)

    @pytest.mark.cuda
    def test_cuda(self, clean_burst):
        x, y, H, F = clean_burst
        res = super_resolve(y.cuda(), H.cuda(), F, method="map_huber", max_iter=2)
        assert res.x.is_cuda
        ref = super_resolve(y, H, F, method="map_huber", max_iter=2)
        assert torch.allclose(res.x.cpu(), ref.x, atol=1e-3)


def test_singular_homography_refused():
    import pytest
    import torch

    from srtorch.solvers import super_resolve

    H = torch.eye(3).repeat(3, 1, 1)
    H[2] = 0.0
    with pytest.raises(ValueError, match=r"frame\(s\) \[2\] is singular"):
        super_resolve(torch.rand(1, 3, 1, 8, 8), H, 2, max_iter=1)


@pytest.mark.parametrize("B", [1, 2])
def test_sd_fast_path_matches_autograd_path(rng, B):
    # the no-grad path updates A x in place and takes BLAS inner products for the step;
    # it must follow the same iterates as the plain (differentiable) formulas
    from srtorch.operators import burst_operator
    from srtorch.operators.registry import random_test_homographies
    from srtorch.solvers.steepest_descent import sr_steepest_descent_Gevrekci2009 as sd

    H = random_test_homographies(4, (6, 7), batch=B, generator=rng)
    op = burst_operator(H, 2, 1.0, (12, 14))
    y = torch.rand(B, 4, 3, 6, 7, generator=rng)
    w = (torch.rand(B, 4, 1, 6, 7, generator=rng) > 0.2).float()
    x0 = torch.rand(B, 3, 12, 14, generator=rng)
    fast = sd(op, y, x0, weights=w, max_iter=6, tol=0)
    slow = sd(op, y, x0, weights=w, max_iter=6, tol=0, differentiable=True)
    torch.testing.assert_close(fast.x, slow.x.detach(), rtol=1e-4, atol=1e-5)
    assert all(b < a for a, b in zip(fast.history["cost"], fast.history["cost"][1:]))
    assert fast.final_cost < fast.history["cost"][-1]
