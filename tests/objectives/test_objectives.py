"""The objectives layer: penalties (value / gradient / prox / IRLS), priors, problems, solver interface."""

from __future__ import annotations

import inspect

import pytest
import torch

from srtorch.objectives import L1, Charbonnier, GroupL2, Huber, Prior, Problem, Quadratic, QuadraticTerm
from srtorch.operators import priors
from srtorch.solvers import SOLVERS, takes_prediction

G = torch.Generator().manual_seed(0)
PENALTIES = {
    "quadratic": Quadratic(),
    "huber": Huber(0.3),
    "l1": L1(),
    "group_l2": GroupL2(0.05),
    "charbonnier": Charbonnier(0.3),
    "charbonnier_coupled": Charbonnier(torch.tensor([0.2, 0.5], dtype=torch.float64), coupled=True),
}


def _z():
    return torch.randn(2, 3, 2, 5, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64)


@pytest.mark.parametrize("name", ["quadratic", "huber", "group_l2", "charbonnier", "charbonnier_coupled"])
def test_gradient_is_the_derivative_of_the_cost(name):
    phi = PENALTIES[name]
    z = _z().requires_grad_()
    mu = torch.tensor([1.0, 2.0], dtype=torch.float64)
    (g,) = torch.autograd.grad(phi.cost(z, mu).sum(), z)
    torch.testing.assert_close(g, mu.view(-1, 1, 1, 1, 1) * phi.grad(z.detach()))


def test_l1_gradient_is_a_subgradient():
    z = _z()
    assert torch.equal(L1().grad(z), torch.sign(z))


@pytest.mark.parametrize("name", ["quadratic", "huber", "l1", "charbonnier", "charbonnier_coupled"])
def test_prox_minimises_its_objective(name):
    """prox(v, t) = argmin φ(z) + ‖z − v‖²/(2t): no random perturbation does better."""
    phi = PENALTIES[name]
    v = _z()
    t = 0.4
    one = torch.ones(v.shape[0], dtype=v.dtype)

    def obj(z):
        return phi.cost(z, one) + ((z - v) ** 2).flatten(1).sum(1) / (2 * t)

    p = phi.prox(v, t)
    g = torch.Generator().manual_seed(2)
    for _ in range(20):
        q = p + 1e-3 * torch.randn(p.shape, generator=g, dtype=p.dtype)
        assert bool((obj(p) <= obj(q) + 1e-12).all())


def test_group_prox_is_the_group_soft_threshold():
    phi = GroupL2(0.0)
    v = _z()
    p = phi.prox(v, 0.5)
    n = v.pow(2).sum(2, keepdim=True).sum(1, keepdim=True).sqrt()
    torch.testing.assert_close(p, v * (1 - 0.5 / n).clamp_min(0))
    with pytest.raises(ValueError, match="eps = 0"):
        GroupL2(0.1).prox(v, 0.5)


@pytest.mark.parametrize("name", ["huber", "l1", "group_l2", "charbonnier", "charbonnier_coupled"])
def test_irls_majoriser_touches_the_penalty_with_its_gradient(name):
    """½ μ Σ u z² has the penalty's gradient at the point it was frozen at (lagged diffusivity)."""
    phi = PENALTIES[name]
    z = _z() + 0.01  # no exact zeros (L1's weights are floored there)
    u = phi.irls_weights(z)
    torch.testing.assert_close(u * z, phi.grad(z))


def test_charbonnier_gradient_matches_finite_differences():
    """Central differences of the cost (float64) agree with μ φ'(z) (coupled channels, per-burst ε)."""
    phi = Charbonnier(torch.tensor([0.1, 0.4], dtype=torch.float64), coupled=True)
    z = _z()
    mu = torch.tensor([1.5, 0.5], dtype=torch.float64)
    g = mu.view(-1, 1, 1, 1, 1) * phi.grad(z)
    gen = torch.Generator().manual_seed(3)
    for _ in range(5):
        d = torch.randn(z.shape, generator=gen, dtype=z.dtype)
        h = 1e-6
        fd = (phi.cost(z + h * d, mu) - phi.cost(z - h * d, mu)) / (2 * h)
        torch.testing.assert_close(fd, (g * d).flatten(1).sum(1), rtol=1e-6, atol=1e-8)


def test_charbonnier_is_the_quadratic_for_small_differences_and_linear_across_edges():
    phi = Charbonnier(0.5)
    one = torch.ones(1, dtype=torch.float64)
    small = torch.full((1, 4), 1e-4, dtype=torch.float64)
    assert float(phi.cost(small, one)) == pytest.approx(float(Quadratic().cost(small, one)), rel=1e-6)
    big = torch.tensor([[100.0, 200.0]], dtype=torch.float64)
    # ε² (√(1 + z²/ε²) − 1) → ε |z| − ε²
    assert float(phi.cost(big, one)) == pytest.approx(0.5 * 300 - 2 * 0.25, rel=1e-4)
    coupled = Charbonnier(0.5, coupled=True)
    z = torch.tensor([[[3.0], [3.0], [3.0]]], dtype=torch.float64)  # one edge in every channel
    assert torch.equal(coupled.irls_weights(z), phi.irls_weights(z))  # equal channels: same weights
    with pytest.raises(ValueError, match="eps must be > 0"):
        Charbonnier(0.0)
    with pytest.raises(ValueError, match="eps must be > 0"):
        Charbonnier(torch.tensor([0.1, 0.0]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_charbonnier_follows_the_input_dtype_and_device(dtype):
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    z = torch.randn(2, 3, 4, 5, 6, dtype=dtype, device=dev)
    phi = Charbonnier(torch.tensor([0.1, 0.2]), coupled=True)  # ε given in float32 on the CPU
    mu = torch.ones(2, dtype=dtype, device=dev)
    for out in (phi.cost(z, mu), phi.grad(z), phi.irls_weights(z), phi.prox(z, 0.3)):
        assert out.dtype == dtype and out.device == z.device
    assert phi.irls_weights(z).shape == z.shape


def test_charbonnier_irls_reduces_the_objective():
    """Lagged diffusivity on data + μ φ(L x): each reweighted quadratic solve lowers the true objective
    (the majoriser property)."""
    from srtorch.solvers._loop import Loop
    from srtorch.solvers.cg import irls

    op, y, w, x0 = _burst()
    mu = torch.tensor([0.05], dtype=torch.float64)
    pb = Problem(op, y, w, [Prior(priors.PairDifferences(), Charbonnier(0.05, coupled=True), mu)])
    res = irls(pb, x0, Loop("irls", max_iter=8, tol=0.0), inner_iter=30)
    c = res.history["cost"] + [res.final_cost]
    assert all(b <= a * (1 + 1e-10) for a, b in zip(c, c[1:])), c
    assert c[-1] < c[0]


def test_huber_is_quadratic_then_linear():
    phi = Huber(1.0)
    z = torch.tensor([[0.5, -3.0]])
    assert phi.cost(z, torch.ones(1)).item() == pytest.approx(0.5 * (0.25 + 5.0))
    with pytest.raises(ValueError, match="T must be > 0"):
        Huber(0.0)


def test_quadratic_term_fast_paths_match_the_stack():
    """PairDifferences: A_adjoint_A and sq_norm by slicing equal Lᵀ(L x) and ‖L x‖² of the stack."""
    L = priors.PairDifferences()
    x = torch.randn(2, 3, 6, 7, generator=G, dtype=torch.float64)
    mu = torch.tensor([0.3, 1.2], dtype=torch.float64)
    t = QuadraticTerm(mu, L)
    slow = QuadraticTerm(mu, L.A, L.A_adjoint)
    torch.testing.assert_close(t.normal(x), slow.normal(x))
    torch.testing.assert_close(t.cost(x), slow.cost(x))


def test_weighted_normal_fast_path_matches_the_stack():
    """PairDifferences.A_adjoint_U_A(x, u) by slicing = Lᵀ(u · L x) of the stack (u coupled over the
    channels, an expanded view), also on the autograd path."""
    L = priors.PairDifferences()
    x = torch.randn(2, 3, 6, 7, generator=G, dtype=torch.float64)
    u = torch.rand(2, 1, 4, 6, 7, generator=G, dtype=torch.float64).expand(2, 3, 4, 6, 7)
    mu = torch.tensor([0.3, 1.2], dtype=torch.float64)
    fast = QuadraticTerm(mu, L, u=u)
    slow = QuadraticTerm(mu, L.A, L.A_adjoint, u=u)
    torch.testing.assert_close(fast.normal(x), slow.normal(x))
    xg = x.clone().requires_grad_()
    torch.testing.assert_close(fast.normal(xg), slow.normal(x))


def test_gmrf_pairs_cover_the_border_the_valid_cliques_miss():
    """The one GMRF counts every pixel pair inside the image; the 3x3 valid-window cliques skip
    the pairs on the one-pixel border (the two conventions before session 6)."""
    x = torch.zeros(1, 1, 5, 5, dtype=torch.float64)
    x[..., 0, 0] = 1.0  # a corner pixel: only pairs with a border pixel see it
    pairs = QuadraticTerm(torch.ones(1, dtype=x.dtype), priors.PairDifferences()).cost(x)
    valid = QuadraticTerm(torch.ones(1, dtype=x.dtype), priors.Cliques(priors.gmrf_cliques())).cost(x)
    assert float(pairs) == pytest.approx(0.5 * (1 + 1 + 0.5)) and float(valid) == 0.0


class _Id(priors.Identity):
    def A(self, x):  # noqa: N802
        return x.unsqueeze(1)

    def A_adjoint(self, y):  # noqa: N802
        return y.sum(1)


def test_problem_cost_adds_data_and_priors():
    y = torch.rand(1, 1, 2, 5, 5, generator=G, dtype=torch.float64)
    x = torch.rand(1, 2, 5, 5, generator=G, dtype=torch.float64)
    w = torch.rand(1, 1, 1, 5, 5, generator=G, dtype=torch.float64)
    mu = torch.tensor([0.7], dtype=torch.float64)
    pb = Problem(
        _Id(), y, w, [Prior(priors.Gradient(), Huber(0.1), mu), Prior(priors.Identity(), Quadratic(), mu)]
    )
    r = y[:, 0] - x
    z = priors.grad_fwd(x)
    huber = torch.where(z.abs() <= 0.1, z * z, 0.2 * z.abs() - 0.01)
    expect = 0.5 * (w[:, 0] * r * r).sum() + 0.5 * 0.7 * huber.sum() + 0.5 * 0.7 * (x * x).sum()
    assert float(pb.cost(x)) == pytest.approx(float(expect))
    l1 = Problem(_Id(), y, w, data="l1")
    assert float(l1.cost(x)) == pytest.approx(float((w[:, 0] * r.abs()).sum()))
    with pytest.raises(ValueError, match="data must be"):
        Problem(_Id(), y, data="l3")
    with pytest.raises(TypeError, match="not quadratic"):
        pb.quadratic_terms()


def test_prior_gradient_matches_autograd():
    x = torch.rand(2, 3, 6, 6, generator=G, dtype=torch.float64).requires_grad_()
    mu = torch.tensor([0.5, 2.0], dtype=torch.float64)
    p = Prior(priors.OpponentGradient(), GroupL2(0.01), mu)
    (g,) = torch.autograd.grad(p.cost(x).sum(), x)
    torch.testing.assert_close(g, p.gradient(x.detach()))


def test_takes_prediction_agrees_with_the_solver_signatures():
    for m in SOLVERS:
        assert takes_prediction(m) == ("Ax0" in inspect.signature(SOLVERS[m]).parameters), m
    with pytest.raises(ValueError, match="unknown SR method|choose|one of"):
        takes_prediction("nope")


def _burst():
    from srtorch.operators import burst_operator, gaussian_psf
    from srtorch.operators.registry import random_test_homographies

    g = torch.Generator().manual_seed(5)
    H = random_test_homographies(4, (6, 7), generator=g)
    op = burst_operator(H, 2, gaussian_psf(1.0, 5, dtype=torch.float64), (12, 14))
    x = torch.rand(1, 3, 12, 14, generator=g, dtype=torch.float64)
    y = op.A(x) + 0.01 * torch.randn(op.A(x).shape, generator=g, dtype=torch.float64)
    w = torch.rand(1, 4, 1, 6, 7, generator=g, dtype=torch.float64)
    return op, y, w, torch.full_like(x, 0.5)


@pytest.mark.parametrize(("prior", "method"), [("tikhonov", "cg"), ("gmrf", "cg"), ("huber", "irls")])
def test_named_map_methods_are_configurations_of_minimise(prior, method):
    """sr_map = minimise(map_problem(...)) bit for bit: the paper module only names a configuration."""
    from srtorch.objectives import kappa
    from srtorch.solvers import minimise, sr_map
    from srtorch.solvers.map_priors import map_problem

    op, y, w, x0 = _burst()
    lam, it = 0.01, 5
    ref = sr_map(op, y, x0, prior=prior, weights=w, lam=lam, max_iter=it, T=0.01, inner_iter=3)
    pb = map_problem(op, y, w, lam * kappa(y, w, 4.0), prior, 0.01)
    res = minimise(pb, x0, max_iter=it, inner_iter=3)
    assert res.method == method and torch.equal(res.x, ref.x)
    assert res.history["cost"] == ref.history["cost"]


def test_minimise_sd_and_cg_without_priors_match_the_named_solvers():
    from srtorch.solvers import minimise, sr_cg, sr_steepest_descent_Gevrekci2009

    op, y, w, x0 = _burst()
    pb = Problem(op, y, w)
    assert torch.equal(
        minimise(pb, x0, method="sd", max_iter=3).x,
        sr_steepest_descent_Gevrekci2009(op, y, x0, weights=w, max_iter=3).x,
    )
    assert torch.equal(minimise(pb, x0, method="cg", max_iter=4).x, sr_cg(op, y, x0, weights=w, max_iter=4).x)


def test_sd_with_a_quadratic_prior_descends_to_the_cg_minimiser():
    from srtorch.solvers import minimise

    op, y, w, x0 = _burst()
    mu = torch.tensor([0.05], dtype=torch.float64)
    pb = Problem(op, y, w, [Prior(priors.PairDifferences(), Quadratic(), mu)])
    sd = minimise(pb, x0, method="sd", max_iter=300, tol=0)
    cg = minimise(pb, x0, method="cg", max_iter=300, tol=0)
    c = sd.history["cost"]
    assert all(b <= a + 1e-12 for a, b in zip(c, c[1:]))
    assert float(sd.final_cost) == pytest.approx(float(cg.final_cost), rel=1e-6)


def test_minimise_validates():
    from srtorch.solvers import minimise

    op, y, w, x0 = _burst()
    huber = Problem(op, y, w, [Prior(priors.Gradient(), Huber(0.1), torch.ones(1, dtype=y.dtype))])
    with pytest.raises(ValueError, match="needs quadratic priors"):
        minimise(huber, x0, method="cg")
    with pytest.raises(ValueError, match="least-squares"):
        minimise(Problem(op, y, w, data="l1"), x0)
    with pytest.raises(ValueError, match="method"):
        minimise(huber, x0, method="newton")


def test_a_number_as_the_prior_weight():
    x = torch.rand(2, 3, 5, 6, generator=G, dtype=torch.float64)
    a = Prior(priors.PairDifferences(), Quadratic(), 0.5)
    b = Prior(priors.PairDifferences(), Quadratic(), torch.full((2,), 0.5, dtype=x.dtype))
    torch.testing.assert_close(a.cost(x), b.cost(x))
    torch.testing.assert_close(a.quadratic().normal(x), b.quadratic().normal(x))
    torch.testing.assert_close(a.gradient(x), b.gradient(x))
    assert a.quadratic().normal(x).dtype == torch.float64


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_noise_sigma_equals_the_conv2d_mask(dtype):
    """Nine shifted adds (row-major) give F.conv2d's Immerkaer response bit for bit on the CPU."""
    import math

    import torch.nn.functional as F

    from srtorch.objectives.noise import noise_sigma_Immerkaer1996

    g = torch.Generator().manual_seed(4)
    M = torch.tensor([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]], dtype=dtype)
    for shape in [(3, 97, 131), (2, 2, 5, 7), (1, 3, 3)]:
        y = torch.rand(*shape, generator=g, dtype=dtype)
        h, w = shape[-2:]
        z = F.conv2d(y.reshape(-1, 1, h, w), M.view(1, 1, 3, 3)).abs().flatten(1).sum(1)
        expected = (math.sqrt(math.pi / 2) / (6 * (h - 2) * (w - 2)) * z).view(shape[:-2])
        out = noise_sigma_Immerkaer1996(y)
        assert out.dtype == dtype and out.shape == shape[:-2]
        assert torch.equal(out, expected)
    y = torch.rand(1, 16, 16, generator=g, dtype=dtype, requires_grad=True)
    noise_sigma_Immerkaer1996(y).sum().backward()
    assert y.grad is not None and bool(torch.isfinite(y.grad).all())
