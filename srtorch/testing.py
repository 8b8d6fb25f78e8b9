"""Public checks for linear operators: exact adjoint, agreement with autograd, linearity.

Use them to test your own :class:`~srtorch.operators.LinearOperator` subclasses;
srtorch's contract suite (``tests/operators/test_contracts.py``) runs them on every
entry of :data:`srtorch.operators.REGISTRY`.

Convention:
    The relative adjoint error is ``|<A x, y> - <x, Aᵀ y>| / (‖A x‖ ‖y‖)`` with random
    Gaussian ``x`` and ``y``; an exact adjoint gives about ``1e-16`` in float64.
    Checks run on the operator as given: build it (and its buffers) in the dtype
    and device you want to test.
"""

from __future__ import annotations

import torch

from srtorch.operators.base import LinearOperator

__all__ = ["adjoint_error", "check_adjoint", "check_adjoint_vjp", "check_linearity"]


def _randn(shape, dtype, device, generator) -> torch.Tensor:
    return torch.randn(*shape, generator=generator, dtype=dtype).to(device)


def _x_Ax_y(op: LinearOperator, x_shape, dtype, device, generator):
    """The set-up of the checks: random ``x``, ``A x`` and a random ``y`` of the shape of ``A x``."""
    x = _randn(x_shape, dtype, device, generator)
    with torch.no_grad():
        Ax = op.A(x)
    return x, Ax, _randn(Ax.shape, dtype, device, generator)


def _passed(op: LinearOperator, err: float, tol: float, failure: str) -> float:
    """Return ``err`` if it is below ``tol``, else raise ``AssertionError`` naming the operator."""
    if not err < tol:
        raise AssertionError(f"{type(op).__name__}: {failure}")
    return err


def adjoint_error(
    op: LinearOperator,
    x_shape: tuple[int, ...],
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
) -> float:
    """Relative adjoint error ``|<A x, y> - <x, Aᵀ y>| / (‖A x‖ ‖y‖)`` for random ``x``, ``y``.

    Args:
        op: the operator.
        x_shape: input shape of ``op``.
        dtype: dtype of the random vectors (float64 for a meaningful test).
        device: their device.
        generator: CPU generator of the random vectors.

    Returns:
        The relative error (0 when ``A x = 0``).

    Example:
        >>> from srtorch.operators import Downsample
        >>> adjoint_error(Downsample(2, (5, 6)), (1, 1, 5, 6)) < 1e-12
        True
    """
    x, Ax, y = _x_Ax_y(op, x_shape, dtype, device, generator)
    with torch.no_grad():
        ATy = op.A_adjoint(y)
        if ATy.shape != x.shape:
            raise AssertionError(f"A_adjoint returned shape {tuple(ATy.shape)}, expected {tuple(x.shape)}")
        lhs = (Ax * y).sum()
        rhs = (x * ATy).sum()
        den = Ax.norm() * y.norm()
        return 0.0 if float(den) == 0 else float((lhs - rhs).abs() / den)


def check_adjoint(
    op: LinearOperator,
    x_shape: tuple[int, ...],
    *,
    tol: float = 1e-10,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
) -> float:
    """Assert that ``op.A_adjoint`` is the adjoint of ``op.A`` (relative error below ``tol``).

    Returns:
        The relative error (see :func:`adjoint_error`).

    Raises:
        AssertionError: the error is ``tol`` or more, or the adjoint has the wrong shape.

    Example:
        >>> from srtorch.operators import Blur
        >>> err = check_adjoint(Blur(torch.rand(5, 4, dtype=torch.float64), "reflect"), (2, 3, 7, 6))
    """
    err = adjoint_error(op, x_shape, dtype=dtype, device=device, generator=generator)
    return _passed(op, err, tol, f"relative adjoint error {err:.3e} >= {tol:.1e}")


def check_adjoint_vjp(
    op: LinearOperator,
    x_shape: tuple[int, ...],
    *,
    tol: float = 1e-10,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
) -> float:
    """Assert ``A_adjoint(y)`` equals the autograd adjoint (vjp of ``A``) in max-abs, relative to its scale.

    Returns:
        ``max |Aᵀy - vjp(y)| / max |vjp(y)|``.

    Example:
        >>> from srtorch.operators import CFASample
        >>> check_adjoint_vjp(CFASample("RGGB"), (1, 3, 4, 5)) < 1e-12
        True
    """
    x, _, y = _x_Ax_y(op, x_shape, dtype, device, generator)
    _, vjp = torch.func.vjp(op.A, torch.zeros_like(x))
    ref = vjp(y)[0]
    with torch.no_grad():
        got = op.A_adjoint(y)
    scale = float(ref.abs().max())
    err = float((got - ref).abs().max()) / (scale if scale > 0 else 1.0)
    return _passed(op, err, tol, f"adjoint differs from autograd vjp by {err:.3e} (relative)")


def check_linearity(
    op: LinearOperator,
    x_shape: tuple[int, ...],
    *,
    tol: float = 1e-10,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
) -> float:
    """Assert ``A(a x1 + b x2) = a A x1 + b A x2`` and the same for ``A_adjoint``.

    Returns:
        The larger relative max-abs deviation of the two.

    Example:
        >>> from srtorch.operators import Downsample
        >>> check_linearity(Downsample(3, (7, 8)), (2, 1, 7, 8)) < 1e-12
        True
    """
    a, b = 0.7, -1.9
    errs = []
    shape = x_shape
    with torch.no_grad():
        for f in (op.A, op.A_adjoint):  # the adjoint on random vectors of the shape of A's output
            u1, u2 = _randn(shape, dtype, device, generator), _randn(shape, dtype, device, generator)
            lhs, rhs = f(a * u1 + b * u2), a * f(u1) + b * f(u2)
            errs.append(float((lhs - rhs).abs().max()) / max(float(rhs.abs().max()), 1e-300))
            shape = lhs.shape
    err = max(errs)
    return _passed(op, err, tol, f"not linear, relative deviation {err:.3e}")
