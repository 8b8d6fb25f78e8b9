"""The edge-preserving GMRF of ``sr_cg(edge=...)``: Charbonnier on the pair differences by lagged
diffusivity, CG restarts that carry the residual (no operator), validation, dtype / device."""

from __future__ import annotations

import pytest
import torch

from srtorch.objectives import Charbonnier, Prior, Problem, QuadraticTerm
from srtorch.operators import burst_operator, gaussian_psf
from srtorch.operators.priors import PairDifferences
from srtorch.operators.registry import random_test_homographies
from srtorch.solvers import sr_cg
from srtorch.solvers._loop import Loop, kappa
from srtorch.solvers.cg import cg_solve, edge_scale


def _data(dtype=torch.float64, device="cpu"):
    g = torch.Generator().manual_seed(7)
    H = random_test_homographies(5, (10, 12), generator=g).to(dtype)
    op = burst_operator(H.to(device), 2, gaussian_psf(1.0, 5, dtype=dtype, device=device), (20, 24))
    x = torch.zeros(1, 3, 20, 24, dtype=dtype)
    x[..., 9:] = 0.8  # a step edge and a textured band on a flat background
    x[..., 4:8, :] += 0.1
    x = x.to(device)
    y = op.A(x)
    y = y + 0.01 * torch.randn(y.shape, generator=g, dtype=dtype).to(device)
    return op, y, torch.full_like(x, 0.4), x


def test_restarts_equal_cg_from_scratch_on_each_reweighted_system():
    """edge=e, reweight=1, 4 iterations = 2 CG steps on the GMRF reweighted at x0, then 2 fresh CG
    steps (residual recomputed with operators) reweighted at that estimate: the carried residual is
    the true one."""
    op, y, x0, _ = _data()
    lam = 0.01
    res = sr_cg(op, y, x0, prior="gmrf", lam=lam, max_iter=4, tol=0.0, edge=2.0, reweight=1)
    mu = lam * kappa(y, None, 4.0)
    L = PairDifferences()
    pb = Problem(op, y, None, [Prior(L, mu=mu)])
    eps = edge_scale(L.A(x0).pow(2).mean(1, keepdim=True), 2.0)  # from the stack: the generic path
    phi = Charbonnier(eps, coupled=True)
    x = x0
    for _ in range(2):
        term = QuadraticTerm(mu, L, u=phi.irls_weights(L.A(x)))
        x, _ = cg_solve(pb, x, Loop("cg", max_iter=2, tol=0.0), terms=[term], track=False)
    torch.testing.assert_close(res.x, x, rtol=1e-9, atol=1e-10)
    assert res.iterations == 4 and res.info["edge_eps"] == pytest.approx(eps.tolist())


def test_channel_msq_and_weights_without_the_stack_match_the_stack():
    from srtorch.solvers.cg import difference_msq

    x = torch.randn(2, 3, 9, 8, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    L = PairDifferences()
    z = L.A(x)
    torch.testing.assert_close(difference_msq(L, x), z.pow(2).mean(1, keepdim=True))
    phi = Charbonnier(torch.tensor([0.2, 0.6], dtype=x.dtype), coupled=True)
    torch.testing.assert_close(phi.weights_from_msq(L.channel_msq(x)).expand_as(z), phi.irls_weights(z))


def test_edge_prior_lowers_its_objective_and_keeps_the_edge_sharper():
    op, y, x0, x_true = _data()
    lam = 0.05
    quad = sr_cg(op, y, x0, prior="gmrf", lam=lam, max_iter=30, tol=0.0, precondition="fourier")
    edge = sr_cg(op, y, x0, prior="gmrf", lam=lam, max_iter=30, tol=0.0, precondition="fourier",
                 edge=1.0, reweight=4)  # fmt: skip
    mu = lam * kappa(y, None, 4.0)
    L = PairDifferences()
    phi = Charbonnier(torch.tensor(edge.info["edge_eps"], dtype=y.dtype), coupled=True)
    pb = Problem(op, y, None, [Prior(L, phi, mu)])
    assert float(pb.cost(edge.x)) == pytest.approx(edge.final_cost, rel=1e-9)
    assert float(pb.cost(edge.x)) < float(pb.cost(quad.x)) < float(pb.cost(x0))
    err_q = (quad.x - x_true)[..., 4:-4, 4:-4].pow(2).mean()
    err_e = (edge.x - x_true)[..., 4:-4, 4:-4].pow(2).mean()
    assert float(err_e) < float(err_q)


def test_edge_options_are_validated():
    op, y, x0, _ = _data()
    with pytest.raises(ValueError, match="edge must be"):
        sr_cg(op, y, x0, prior="gmrf", lam=0.01, edge=0.0)
    with pytest.raises(ValueError, match="difference prior"):
        sr_cg(op, y, x0, prior="ridge", lam=0.01, edge=1.0)
    with pytest.raises(ValueError, match="reweight must be"):
        sr_cg(op, y, x0, prior="gmrf", lam=0.01, edge=1.0, reweight=-1)
    plain = sr_cg(op, y, x0, prior="gmrf", lam=0.0, max_iter=2, edge=1.0)  # no prior: plain CG
    torch.testing.assert_close(plain.x, sr_cg(op, y, x0, prior="gmrf", lam=0.0, max_iter=2).x)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_edge_cg_follows_the_input_dtype_and_device(dtype):
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    op, y, x0, _ = _data(dtype, dev)
    res = sr_cg(op, y, x0, prior="gmrf", lam=0.01, max_iter=3, edge=2.0, reweight=1, precondition="fourier")
    assert res.x.dtype == dtype and res.x.device == y.device
    assert bool(torch.isfinite(res.x).all())
