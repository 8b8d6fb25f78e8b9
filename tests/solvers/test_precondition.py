"""Preconditioned CG (Fourier / circulant preconditioner), the fast paths of cg / sd, and their contracts."""

from __future__ import annotations

import pytest
import torch

from srtorch.objectives import Problem
from srtorch.operators import burst_operator, gaussian_psf
from srtorch.solvers import super_resolve
from srtorch.solvers._loop import Loop
from srtorch.solvers.cg import DifferenceTerm, cg_solve, sr_cg
from srtorch.solvers.precondition import fourier_preconditioner, prior_spectrum, psf_power_spectrum
from srtorch.solvers.steepest_descent import sr_steepest_descent_Gevrekci2009 as sr_sd


def _burst(n=6, h=20, w=18, F=2, dtype=torch.float64, seed=0, noise=0.0):
    g = torch.Generator().manual_seed(seed)
    H = torch.eye(3, dtype=dtype).repeat(n, 1, 1)
    H[1:, :2, 2] = torch.rand(n - 1, 2, generator=g, dtype=dtype) * 1.5 - 0.75
    x = torch.rand(1, 2, F * h, F * w, generator=g, dtype=dtype)
    x = torch.nn.functional.avg_pool2d(x, 3, 1, 1, count_include_pad=False)  # some smoothness
    op = burst_operator(H, F, gaussian_psf(1.0 * F, dtype=dtype), (F * h, F * w))
    y = op.A(x) + noise * torch.randn(op.A(x).shape, generator=g, dtype=dtype)
    return op, y, x, H


def test_power_spectrum_is_one_at_dc_and_decays():
    s = psf_power_spectrum(gaussian_psf(2.0, dtype=torch.float64), (32, 32))
    assert s.shape == (32, 17)
    assert abs(float(s[0, 0]) - 1.0) < 1e-9
    assert float(s[16, 16]) < 1e-3 and float(s.min()) >= 0
    lap = prior_spectrum(torch.tensor([[[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]]]), (8, 8))
    assert abs(float(lap[0, 0])) < 1e-9 and abs(float(lap[4, 4]) - 64.0) < 1e-5  # (4 + 4)^2 at Nyquist


def test_preconditioner_is_symmetric_positive_definite():
    op, y, x, _ = _burst()
    P = fourier_preconditioner(op, torch.tensor([1.5], dtype=torch.float64), tau=0.05)
    g = torch.Generator().manual_seed(1)
    a = torch.randn(1, 2, 40, 36, generator=g, dtype=torch.float64)
    b = torch.randn(1, 2, 40, 36, generator=g, dtype=torch.float64)
    assert abs(float((P(a) * b).sum() - (a * P(b)).sum())) < 1e-9 * float(a.norm() * b.norm())
    assert float((P(a) * a).sum()) > 0
    # the floor bounds the amplification: P <= 1 / (kappa tau)
    assert float(P(a).norm()) <= float(a.norm()) / (1.5 * 0.05) * (1 + 1e-9)
    with pytest.raises(ValueError, match="tau"):
        fourier_preconditioner(op, torch.tensor([1.0]), tau=0.0)


def test_difference_term_normal_is_the_gradient_of_its_cost():
    t = DifferenceTerm(torch.tensor([0.7], dtype=torch.float64))
    x = torch.randn(2, 3, 7, 9, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(t.cost(x).sum(), x)
    with torch.no_grad():
        fast = t.normal(x)
    assert torch.allclose(g, fast, atol=1e-12)
    assert torch.allclose(g, t.normal(x), atol=1e-12)  # the autograd path


@pytest.mark.parametrize("prior", ["ridge", "gmrf"])
def test_pcg_converges_to_the_cg_minimiser(prior):
    op, y, x_true, _ = _burst(noise=0.01)
    x0 = torch.zeros_like(x_true)
    ref = sr_cg(op, y, x0, lam=0.05, prior=prior, max_iter=400, tol=0.0)
    pcg = sr_cg(op, y, x0, lam=0.05, prior=prior, precondition="fourier", max_iter=60, tol=0.0)
    assert abs(pcg.final_cost - ref.final_cost) < 1e-9 * ref.final_cost
    err = float((pcg.x - ref.x).norm() / ref.x.norm())
    assert err < 1e-6, err


def test_pcg_is_faster_than_cg_in_iterations():
    # equal iteration budgets on the front door's problem (coverage weights): the preconditioned
    # iterate is far closer to the minimiser
    op, y, x_true, H = _burst(n=8, h=32, w=32, noise=0.01)
    opts = dict(method="cg", lam=0.01, prior="gmrf", tol=0.0)
    ref = super_resolve(y, H, 2, max_iter=300, **opts).x
    e = {}
    for name, kw in {"cg": {}, "pcg": {"precondition": "fourier", "tau": 0.01}}.items():
        r = super_resolve(y, H, 2, max_iter=3, **opts, **kw)
        e[name] = float((r.x - ref)[..., 6:-6, 6:-6].norm() / ref[..., 6:-6, 6:-6].norm())
    assert e["pcg"] < 0.5 * e["cg"], e


def test_track_false_gives_the_same_iterates_without_bookkeeping():
    op, y, x_true, _ = _burst()
    x0 = torch.zeros_like(x_true)
    a = sr_cg(op, y, x0, lam=0.02, prior="gmrf", precondition="fourier", max_iter=4, tol=0.0)
    b = sr_cg(op, y, x0, lam=0.02, prior="gmrf", precondition="fourier", max_iter=4, tol=0.0, track=False)
    assert torch.allclose(a.x, b.x, atol=1e-12)
    assert all(c == c for c in a.history["cost"]) and all(c != c for c in b.history["cost"])
    assert len(a.info["rel_residual"]) == 5 and b.info["rel_residual"] == []
    assert a.final_cost == a.final_cost and b.final_cost != b.final_cost


def test_fresh_and_warm_state_paths_agree():
    # the fresh start computes H^T W (y - H x0) with one adjoint; the warm (state) path the old way
    op, y, x_true, _ = _burst()
    x0 = torch.rand_like(x_true)
    w = torch.rand(y.shape, generator=torch.Generator().manual_seed(3), dtype=y.dtype)
    pb = Problem(op, y, w)
    xa, Axa = cg_solve(
        pb, x0, Loop("cg", max_iter=5, tol=0), terms=[DifferenceTerm(torch.tensor([0.1], dtype=y.dtype))]
    )
    st: dict = {}
    xb, Axb = cg_solve(
        pb, x0, Loop("cg", max_iter=5, tol=0), st, terms=[DifferenceTerm(torch.tensor([0.1], dtype=y.dtype))]
    )
    assert torch.allclose(xa, xb, atol=1e-10) and torch.allclose(Axa, Axb, atol=1e-10)
    assert set(st) == {"b", "Ax", "AtWAx"}


@pytest.mark.parametrize("solver", ["sd", "cg"])
def test_returned_prediction_and_given_Ax0(solver):
    op, y, x_true, _ = _burst()
    x0 = torch.rand_like(x_true)
    f = sr_sd if solver == "sd" else sr_cg
    a = f(op, y, x0, max_iter=4, tol=0.0)
    assert torch.allclose(a.info["Ax"], op.A(a.x), atol=1e-10)
    b = f(op, y, x0, max_iter=4, tol=0.0, Ax0=op.A(x0))
    assert torch.allclose(a.x, b.x, atol=1e-12)
    assert "Ax" not in a.to_dict()["info"]
    with pytest.raises(Exception, match="Ax0"):
        f(op, y, x0, max_iter=1, Ax0=torch.zeros(1, 2, 3, 4, 5, dtype=y.dtype))


def test_bad_options_raise():
    op, y, x_true, _ = _burst()
    x0 = torch.zeros_like(x_true)
    with pytest.raises(ValueError, match="precondition"):
        sr_cg(op, y, x0, precondition="jacobi")
    with pytest.raises(ValueError, match="prior"):
        sr_cg(op, y, x0, prior="tv")


def test_fast_finite_check_still_rejects_nan_and_accepts_huge_values():
    op, y, x_true, _ = _burst(dtype=torch.float32)
    x0 = torch.zeros_like(x_true)
    w = torch.ones_like(y)
    w[0, 1, 0, 2, 2] = float("nan")
    with pytest.raises(ValueError, match="weights holds 1 NaN"):
        sr_cg(op, y, x0, weights=w, max_iter=1)
    big = torch.full_like(y, 3e38)  # finite, but its sum overflows: the exact check decides
    sr_cg(op, y, x0, weights=torch.ones_like(y) * (big > 0), max_iter=0)
    sr_sd(op, big, x0, max_iter=0)


def test_pcg_beats_sd_on_a_synthetic_burst():
    # ground truth: 8 frames, PSF 1 LR px, noise 0.005, x2; 3 PCG iterations vs 10 of sd
    from srtorch.synth import synthesize_burst

    g = torch.Generator().manual_seed(4)
    scene = torch.nn.functional.interpolate(
        torch.rand(1, 3, 24, 24, generator=g), size=(96, 96), mode="bicubic"
    )
    scene = scene.clamp(0, 1)[0]
    sb = synthesize_burst(scene, 8, 2, psf=1.0, noise_sigma=0.005, bits=8, generator=g)
    gt = sb.hr

    def err(res):
        return float((res.x.clamp(0, 1) - gt)[..., 8:-8, 8:-8].pow(2).mean())

    sd = super_resolve(sb.frames, sb.H_ref_src, 2, method="sd", max_iter=10)
    pcg = super_resolve(
        sb.frames,
        sb.H_ref_src,
        2,
        method="cg",
        max_iter=3,
        lam=0.01,
        prior="gmrf",
        precondition="fourier",
        tau=0.01,
    )
    assert err(pcg) < err(sd), (err(pcg), err(sd))


@pytest.mark.cuda
def test_pcg_cuda():
    op, y, x_true, H = _burst(dtype=torch.float32)
    opc = burst_operator(H.float().cuda(), 2, gaussian_psf(2.0, device="cuda"), tuple(x_true.shape[-2:]))
    r = sr_cg(
        opc,
        y.cuda(),
        torch.zeros_like(x_true).cuda(),
        lam=0.01,
        prior="gmrf",
        precondition="fourier",
        max_iter=3,
    )
    assert r.x.is_cuda and torch.isfinite(r.x).all()


def test_no_data_at_all_stays_finite():
    # every weight 0 (e.g. all pixels saturated): kappa = 0, nothing to fit, x0 comes back
    op, y, x_true, _ = _burst(dtype=torch.float32)
    x0 = torch.rand_like(x_true)
    r = sr_cg(
        op, y, x0, weights=torch.zeros_like(y), lam=0.01, prior="gmrf", precondition="fourier", max_iter=3
    )
    assert torch.isfinite(r.x).all()


def test_spectra_cache_equals_a_fresh_build():
    """The robust stage builds one preconditioner per round: the spectra are cached (CPU), bit for bit."""
    import srtorch.solvers.precondition as pc
    from srtorch.operators.priors import gmrf_cliques

    op, _, _, _ = _burst(dtype=torch.float32)
    kap, mu, kernels = torch.tensor([1.5]), torch.tensor([0.02]), gmrf_cliques()
    pc._SPECTRA.clear()
    P1 = fourier_preconditioner(op, kap, tau=0.01, prior=(mu, kernels))
    n = len(pc._SPECTRA)
    assert n == 2  # the PSF's and the prior's
    P2 = fourier_preconditioner(op, 2 * kap, tau=0.01, prior=(mu, kernels))  # only κ differs: a hit
    assert len(pc._SPECTRA) == n
    pc._SPECTRA.clear()
    P3 = fourier_preconditioner(op, 2 * kap, tau=0.01, prior=(mu, kernels))
    assert torch.equal(P2.inv, P3.inv) and not torch.equal(P1.inv, P2.inv)
    # another PSF, HR size or dtype is another entry; a kernel that needs its gradient is never cached
    op64, _, _, _ = _burst(dtype=torch.float64)
    fourier_preconditioner(op64, kap.double(), tau=0.01)
    assert len(pc._SPECTRA) == 3
    k = torch.ones(2, 2, requires_grad=True)
    out = pc._cached(("psf", k, (8, 8), torch.float32, torch.device("cpu")), lambda: torch.zeros(1))
    assert len(pc._SPECTRA) == 3 and out.shape == (1,)
