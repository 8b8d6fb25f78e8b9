"""PSF blur operator ``C(psf)`` (the dissertation's ``B``), per channel, with a stated border mode.

Convention:
    True convolution with the PSF (origin ``k // 2``), same size out; border modes
    ``"zero"`` (default), ``"reflect"``, ``"replicate"``, ``"circular"``, each with an
    exact adjoint (see :mod:`srtorch.operators.functional.blur`). Acts on the last
    three dimensions ``(C, H, W)``; any leading dimensions (batch, frames) pass through.
"""

from __future__ import annotations

import torch

from srtorch.core.checks import check_choice, check_tensor
from srtorch.operators.base import LinearOperator
from srtorch.operators.functional.blur import BORDER_MODES, BorderMode, blur, blur_adjoint, gaussian_psf

__all__ = ["Blur"]


class Blur(LinearOperator):
    """``C``: ``(..., C, H, W)`` -> ``(..., C, H, W)``; self-adjoint up to the kernel flip.

    Args:
        psf: ``(kh, kw)`` or ``(C, kh, kw)`` kernel (may require grad), or a float
            ``sigma`` for :func:`~srtorch.operators.gaussian_psf` with the default size.
        border: ``"zero"``, ``"reflect"``, ``"replicate"`` or ``"circular"``.

    Example:
        >>> op = Blur(1.0)
        >>> op.psf.shape, op.A(torch.rand(2, 3, 8, 5)).shape
        (torch.Size([7, 7]), torch.Size([2, 3, 8, 5]))
    """

    def __init__(self, psf: torch.Tensor | float, border: BorderMode = "zero") -> None:
        super().__init__()
        if not isinstance(psf, torch.Tensor):
            psf = gaussian_psf(float(psf), dtype=torch.get_default_dtype())
        check_tensor(psf, "psf")
        self.register_buffer("psf", psf)
        self.border = check_choice(border, BORDER_MODES, "border mode")

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return blur(x, self.psf, self.border)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return blur_adjoint(y, self.psf, self.border)

    def in_shape(self, y: torch.Tensor) -> tuple[int, ...]:
        return tuple(y.shape)

    def extra_repr(self) -> str:
        return f"psf={tuple(self.psf.shape)}, border={self.border!r}"
