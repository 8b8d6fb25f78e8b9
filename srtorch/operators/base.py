"""Linear operators with exact adjoints: the base class every forward model derives from.

Convention:
    An operator maps a high-resolution image ``x`` of shape ``(B, C, H, W)`` to
    observations ``y`` (for a burst operator: ``(B, N, C, h, w)``). ``A`` is pure:
    it never stores anything about the call. ``A_adjoint`` is the exact adjoint of
    the discrete map, ``<A x, y> = <x, A_adjoint y>`` to float64 precision.
    Composition is written in math order: ``Compose(D, C, W)`` applies ``W`` first.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["Compose", "LinearOperator"]


class LinearOperator(nn.Module):
    """Base class: subclasses implement :meth:`A` and :meth:`A_adjoint`.

    ``forward`` is ``A``, so an operator can sit inside a larger ``nn.Sequential``.
    Subclasses that only implement ``A`` may call :meth:`_adjoint_by_vjp`, which
    is exact for a linear ``A`` (it is the transpose of the computation graph).
    """

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802 - math name
        raise NotImplementedError

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802 - math name
        raise NotImplementedError

    def in_shape(self, y: torch.Tensor) -> tuple[int, ...]:
        """Shape of ``x`` for an observation ``y`` (needed by vjp adjoints); override."""
        raise NotImplementedError

    def A_adjoint_A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802 - math name
        """``Aᵀ A x`` (the normal operator)."""
        return self.A_adjoint(self.A(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.A(x)

    def _adjoint_by_vjp(self, y: torch.Tensor, x_shape: tuple[int, ...]) -> torch.Tensor:
        x0 = torch.zeros(x_shape, device=y.device, dtype=y.dtype)
        _, vjp = torch.func.vjp(self.A, x0)
        return vjp(y)[0]

    def norm_sq(
        self,
        x_like: torch.Tensor,
        *,
        iters: int = 30,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Squared operator norm ``‖A‖²`` (largest eigenvalue of ``AᵀA``) by power iteration.

        Args:
            x_like: a tensor of the input shape, device and dtype.
            iters: power iterations.
            generator: randomness of the start vector.
        """
        v = torch.randn(x_like.shape, generator=generator, dtype=x_like.dtype, device="cpu").to(x_like.device)
        v = v / v.norm()
        lam = torch.zeros((), dtype=x_like.dtype, device=x_like.device)
        with torch.no_grad():
            for _ in range(iters):
                w = self.A_adjoint_A(v)
                lam = (v * w).sum()
                n = w.norm()
                if n == 0:
                    return n
                v = w / n
        return lam


class Compose(LinearOperator):
    """Product of operators in math order: ``Compose(A1, A2)(x) = A1(A2(x))``."""

    def __init__(self, *ops: LinearOperator) -> None:
        super().__init__()
        if not ops:
            raise ValueError("Compose needs at least one operator")
        self.ops = nn.ModuleList(ops)

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        for op in reversed(self.ops):
            x = op.A(x)
        return x

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802
        for op in self.ops:
            y = op.A_adjoint(y)
        return y
