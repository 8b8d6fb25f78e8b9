"""Fourier (circulant) preconditioner of the SR normal equations, truncated so that iterating regularises.

The normal matrix of the burst problem, ``N = Σ_i H_iᵀ W_i H_i`` with
``H_i = D C W_i``, is close to a convolution on the HR grid: over frames with
varied sub-pixel shifts the decimations ``Σ_i W_iᵀ Dᵀ D W_i`` average to
``κ I`` (``κ = Σ_i mean(W_i) / F²``, see :mod:`srtorch.solvers._loop`), and the
bilinear interpolation of a random sub-pixel shift ``t`` has the mean power
response ``(2 + cos ω) / 3`` per axis. So

``N ≈ κ |Ĉ(ω)|² b(ω)``,  ``b(ω) = (2 + cos ω_x)(2 + cos ω_y) / 9``,

a diagonal in the 2-D DFT of the HR grid (``Ĉ``: transfer function of the PSF
convolved with the sensor's ``F x F`` pixel footprint, :func:`~srtorch.operators.sensor_kernel`).
Its inverse, clipped from below at a fraction ``tau`` of its peak,

``P = 1 / (κ max(|Ĉ|² b, tau))``,

is the preconditioner of Hanke, Nagy & Plemmons (1993): the frequencies the
blur passes (``|Ĉ|² b > tau``) converge in a few iterations, those it
suppresses keep the slow, unpreconditioned pace, so early stopping still
regularises (no noise blow-up at the frequencies the PSF removed). Applying
``P`` costs one real FFT pair on the HR image, much less than an operator pair
(``A`` and ``Aᵀ`` on every frame).

Reference:
    M. Hanke, J. G. Nagy and R. J. Plemmons, "Preconditioned iterative
    regularization for ill-posed problems", in *Numerical Linear Algebra*,
    de Gruyter, 1993, pp. 141-163. doi:10.1515/9783110857658.141

Convention:
    HR images ``(B, C, H, W)``; the PSF is the ``(kh, kw)`` HR kernel of the
    operator (centred, odd size); ``P`` is symmetric positive definite (a real
    non-negative multiplier in the DFT domain), as preconditioned CG needs.
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["FourierPreconditioner", "fourier_preconditioner", "prior_spectrum", "psf_power_spectrum"]


def psf_power_spectrum(
    psf: torch.Tensor | None, hr_size: tuple[int, int], *, interpolation: bool = True
) -> torch.Tensor:
    """``|Ĉ(ω)|² b(ω)`` on the ``rfft2`` grid of ``hr_size``: ``(H, W // 2 + 1)``, peak 1 at DC for a
    normalised PSF.

    Args:
        psf: ``(kh, kw)`` HR kernel (or ``(C, kh, kw)``: the channel mean is used), or ``None`` (no blur).
        hr_size: ``(H, W)`` of the HR image.
        interpolation: include the mean bilinear-interpolation response ``b(ω)`` of random
            sub-pixel shifts.

    Example:
        >>> s = psf_power_spectrum(torch.ones(1, 1), (4, 4), interpolation=False)
        >>> s.shape, bool(torch.allclose(s, torch.ones(4, 3)))
        (torch.Size([4, 3]), True)
    """
    H, W = hr_size
    if psf is None:
        dtype, device = torch.float32, None
        p2 = torch.ones(H, W // 2 + 1, dtype=dtype)
    else:
        k = psf if psf.dim() == 2 else psf.mean(0)
        dtype, device = k.dtype, k.device
        # zero-padded to the HR grid (the power spectrum ignores where the kernel sits)
        p2 = torch.fft.rfft2(k, s=(H, W)).abs().square()
    if interpolation:
        wy = 2 * torch.pi * torch.fft.fftfreq(H, dtype=dtype, device=device)
        wx = 2 * torch.pi * torch.fft.rfftfreq(W, dtype=dtype, device=device)
        p2 = p2 * ((2 + torch.cos(wy))[:, None] * (2 + torch.cos(wx))[None, :]) / 9
    return p2


def _safe_kappa(kappa: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``κ`` with the bursts that have no data at all (``κ = 0``, e.g. every pixel saturated) set to 1:
    their normal matrix is 0, any positive preconditioner will do, and ``1 / 0`` would poison the
    iterates with ``inf · 0 = nan``."""
    k = kappa.to(dtype)
    return torch.where(k > 0, k, torch.ones_like(k))


class FourierPreconditioner:
    """``r -> P r`` with ``P = 1 / (κ max(|Ĉ|² b, tau))`` per burst (see the module docstring).

    Args:
        spectrum: ``(H, W // 2 + 1)`` from :func:`psf_power_spectrum`.
        kappa: ``(B,)`` DC gains of the normal matrix.
        tau: floor of the normalised spectrum, in ``(0, 1]``; ``1`` is plain scaling by ``1 / κ``.
        extra: optional ``(B,)`` scalars added to ``κ |Ĉ|² b`` before the floor, e.g. the weight
            ``μ`` of a ridge prior (``μ I`` is diagonal in the DFT too).
        prior: optional ``(B|1, H, W // 2 + 1)`` symbol of a quadratic prior (``μ Σ |K̂_k|²``)
            added to the floored data symbol.

    Example:
        >>> P = FourierPreconditioner(torch.ones(4, 3), torch.tensor([2.0]), tau=0.1)
        >>> float(P(torch.ones(1, 1, 4, 4)).mean())
        0.5
    """

    def __init__(
        self,
        spectrum: torch.Tensor,
        kappa: torch.Tensor,
        *,
        tau: float = 0.05,
        extra: torch.Tensor | None = None,
        prior: torch.Tensor | None = None,
    ) -> None:
        if not 0 < float(tau) <= 1:
            raise ValueError(f"precondition tau must be in (0, 1], got {tau}")
        kap = _safe_kappa(kappa, spectrum.dtype)
        s = spectrum.clamp_min(float(tau))[None] * kap.view(-1, 1, 1)
        if prior is not None:
            s = s + prior
        if extra is not None:
            s = s + extra.to(spectrum.dtype).view(-1, 1, 1)
        self.inv = (1.0 / s)[:, None]  # (B, 1, H, W // 2 + 1)

    def __call__(self, r: torch.Tensor) -> torch.Tensor:
        H, W = r.shape[-2:]
        R = torch.fft.rfft2(r)
        R.mul_(self.inv.to(R.real.dtype))
        return torch.fft.irfft2(R, s=(H, W))


def prior_spectrum(kernels: torch.Tensor, hr_size: tuple[int, int]) -> torch.Tensor:
    """``Σ_k |K̂_k(ω)|²`` of a stack of ``(K, k, k)`` difference kernels on the ``rfft2`` grid of ``hr_size``
    (the DFT symbol of ``Lᵀ L``, up to the border).

    Example:
        >>> s = prior_spectrum(torch.tensor([[[0.0, 1.0, -1.0]]]), (4, 4))
        >>> [round(v, 3) for v in s[0].tolist()]  # |1 - e^{-iω}|² = 2 - 2 cos ω
        [0.0, 2.0, 4.0]
    """
    return torch.fft.rfft2(kernels, s=tuple(hr_size)).abs().square().sum(0)


def fourier_preconditioner(
    op: Any,
    kappa: torch.Tensor,
    *,
    tau: float = 0.05,
    extra: torch.Tensor | None = None,
    prior: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> FourierPreconditioner:
    """The :class:`FourierPreconditioner` of a burst operator (its PSF ``op.blur.psf`` and ``op.hr_size``).

    Args:
        op: burst operator (``hr_size``, ``blur``).
        kappa: ``(B,)`` DC gains.
        tau: floor of the data term's normalised spectrum.
        extra: ``(B,)`` ridge weights ``μ`` (``μ I``).
        prior: ``(mu (B,), kernels (K, k, k))`` of a quadratic difference prior
            ``μ Σ_k ‖K_k x‖²``; its symbol ``μ Σ |K̂_k|²`` is added to the normal matrix's.

    Example:
        >>> from srtorch.operators import burst_operator
        >>> op = burst_operator(torch.eye(3).repeat(2, 1, 1), 2, 2.0, (16, 16))
        >>> P = fourier_preconditioner(op, torch.tensor([0.5]))
        >>> P(torch.rand(1, 3, 16, 16)).shape
        torch.Size([1, 3, 16, 16])
    """
    from srtorch.operators.functional.blur import sensor_kernel

    blur = getattr(op, "blur", None)
    psf = None if blur is None else blur.psf
    # the sensor integrates over each pixel's footprint after the optics: its spectrum is the
    # PSF's times the footprint's (the kernel the burst operator convolves with)
    psf = sensor_kernel(psf, int(getattr(op, "scale", 1)))
    hr_size = tuple(op.hr_size)
    spec = _cached(
        ("psf", psf, hr_size, kappa.dtype, kappa.device),
        lambda: psf_power_spectrum(psf, hr_size).to(dtype=kappa.dtype, device=kappa.device),
    )
    symbol = None
    if prior is not None:
        mu, kernels = prior
        ps = _cached(
            ("prior", kernels, hr_size, kappa.dtype, kappa.device),
            lambda: prior_spectrum(kernels.to(dtype=kappa.dtype, device=kappa.device), hr_size),
        )
        symbol = mu.to(spec.dtype).view(-1, 1, 1) * ps[None]
    return FourierPreconditioner(spec, kappa, tau=tau, extra=extra, prior=symbol)


#: the spectra of the last few (kernel, HR size, dtype) on the CPU: a robust solve builds the same
#: preconditioner once per re-weighting round, and only ``κ`` (the weights) changes between them
_SPECTRA: dict[tuple, torch.Tensor] = {}
_SPECTRA_SIZE = 8


def _cached(key: tuple, make: Any) -> torch.Tensor:
    """``make()``, or the spectrum it made for an equal kernel before (CPU, no autograd; the FFT is
    deterministic, so the cached spectrum equals a new one bit for bit). Callers never modify it."""
    kind, k, hr_size, dtype, device = key
    if k is None:
        full = (kind, None, None, None, hr_size, dtype, str(device))
    elif k.device.type != "cpu" or torch.device(device).type != "cpu" or k.requires_grad:
        return make()
    else:
        full = (kind, k.dtype, tuple(k.shape), tuple(k.flatten().tolist()), hr_size, dtype, str(device))
    out = _SPECTRA.get(full)
    if out is None:
        out = make()
        if out.requires_grad:
            return out
        if len(_SPECTRA) >= _SPECTRA_SIZE:
            _SPECTRA.pop(next(iter(_SPECTRA)))
        _SPECTRA[full] = out
    return out
