"""Tests of the public operator checks (srtorch.testing): they pass exact operators, catch broken ones."""

from __future__ import annotations

import pytest
import torch

from srtorch.operators.base import LinearOperator
from srtorch.testing import adjoint_error, check_adjoint, check_adjoint_vjp, check_linearity


class _Matrix(LinearOperator):
    """``y = M x`` on flattened ``(1, n)`` inputs; ``adjoint`` may be given wrong on purpose."""

    def __init__(self, M: torch.Tensor, adjoint: torch.Tensor | None = None, offset: float = 0.0):
        super().__init__()
        self.M, self.MT, self.offset = M, M.T if adjoint is None else adjoint, offset

    def A(self, x):  # noqa: N802
        return x @ self.M.T + self.offset

    def A_adjoint(self, y):  # noqa: N802
        return y @ self.MT.T


def _M(seed=0):
    return torch.randn(4, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_exact_operator_passes_and_error_is_the_formula():
    op = _Matrix(_M())
    for check in (check_adjoint, check_adjoint_vjp, check_linearity):
        assert check(op, (1, 3), generator=torch.Generator().manual_seed(1)) < 1e-12
    # adjoint_error is |<Ax, y> - <x, ATy>| / (|Ax| |y|) with x, then y, drawn from the generator
    bad = _Matrix(_M(), adjoint=_M().T * 1.5)
    g = torch.Generator().manual_seed(2)
    x = torch.randn(1, 3, generator=g, dtype=torch.float64)
    y = torch.randn(1, 4, generator=g, dtype=torch.float64)
    Ax, ATy = bad.A(x), bad.A_adjoint(y)
    want = float(((Ax * y).sum() - (x * ATy).sum()).abs() / (Ax.norm() * y.norm()))
    got = adjoint_error(bad, (1, 3), generator=torch.Generator().manual_seed(2))
    assert got == pytest.approx(want, rel=1e-12) and got > 0.01


def test_seeded_checks_are_reproducible():
    op = _Matrix(_M(), adjoint=_M().T + 1e-3)
    for check in (adjoint_error, check_adjoint_vjp, check_linearity):
        kw = {"tol": 1.0} if check is not adjoint_error else {}
        a = check(op, (1, 3), generator=torch.Generator().manual_seed(5), **kw)
        b = check(op, (1, 3), generator=torch.Generator().manual_seed(5), **kw)
        assert a == b


def test_broken_operators_fail_with_the_operator_named():
    wrong = _Matrix(_M(), adjoint=_M(1).T)
    with pytest.raises(AssertionError, match=r"_Matrix: relative adjoint error .* >= 1\.0e-10"):
        check_adjoint(wrong, (1, 3))
    with pytest.raises(AssertionError, match="_Matrix: adjoint differs from autograd vjp"):
        check_adjoint_vjp(wrong, (1, 3))
    with pytest.raises(AssertionError, match="_Matrix: not linear"):
        check_linearity(_Matrix(_M(), offset=0.5), (1, 3))
    with pytest.raises(AssertionError, match=r"A_adjoint returned shape \(1, 2\), expected \(1, 3\)"):
        check_adjoint(_Matrix(_M(), adjoint=_M()[:, :2].T), (1, 3))
