"""Mann's parametric camera response fitted to comparagrams (dissertation eq. 1.21-1.24).

S. Mann, "Comparametric equations with practical applications in quantigraphic
image processing", IEEE Trans. Image Processing 9(8), 2000, doi:10.1109/83.855431
(BIBLIOGRAPHY.bib: mann2000).

The "preferred" camera model is ``f(q) = (q^a / (q^a + 1))^c`` (1.21). Two frames
whose exposures differ by the factor ``k`` obey the comparametric equation (1.22)

``z_2 = f(k q) = z_1 k^(a c) / (z_1^(1/c) (k^a - 1) + 1)^c``,

so ``(a, c)`` are found by non-linear least squares on the comparagrams (joint
histograms, :func:`~srtorch.photometric.imf.comparagram`) of consecutive frames,
each cell weighted by its count. Cells with either level outside ``(5, 250) / 255``
are left out (saturation and black clipping are not in the model). srtorch
minimises with L-BFGS on ``(ln a, ln c)``, batched over channels (the channels are
independent, so the joint cost is separable). The inverse is closed form:
``f^-1(z) = (z^(1/c) / (1 - z^(1/c)))^(1/a)``; the last table entry (``z = 1``,
infinite) is extrapolated geometrically.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from srtorch.photometric._common import prepare_burst, prepare_valid
from srtorch.photometric.imf import comparagram
from srtorch.photometric.response import CameraResponse

__all__ = ["crf_Mann2000", "mann_comparametric", "mann_response"]


def mann_response(q: torch.Tensor, a: torch.Tensor | float, c: torch.Tensor | float) -> torch.Tensor:
    """``f(q) = (q^a / (q^a + 1))^c`` (1.21), for ``q >= 0``.

    Example:
        >>> round(float(mann_response(torch.tensor(1.0), 2.0, 0.5)), 4)          # (1/2)^0.5
        0.7071
    """
    qa = q.clamp_min(0) ** a
    return (qa / (qa + 1)) ** c


def mann_comparametric(
    z: torch.Tensor, k: torch.Tensor | float, a: torch.Tensor, c: torch.Tensor
) -> torch.Tensor:
    """The comparametric function ``g(z) = f(k f^-1(z))`` of Mann's model (1.22).

    Example:
        >>> a, c, k = torch.tensor(1.5), torch.tensor(0.4), 2.0
        >>> q = torch.tensor(0.3)
        >>> torch.allclose(mann_comparametric(mann_response(q, a, c), k, a, c), mann_response(k * q, a, c))
        True
    """
    k = torch.as_tensor(k, dtype=z.dtype, device=z.device)
    zc = z.clamp_min(1e-12) ** (1.0 / c)
    ka = k**a
    return torch.exp(torch.log(z.clamp_min(1e-12)) + a * c * torch.log(k) - c * torch.log(zc * (ka - 1) + 1))


def crf_Mann2000(
    burst: torch.Tensor,
    exposure_times: torch.Tensor | Sequence[float],
    *,
    iterations: int = 200,
    valid: torch.Tensor | None = None,
    levels: int = 256,
    low: float = 5.0 / 255.0,
    high: float = 250.0 / 255.0,
) -> CameraResponse:
    """Fit Mann's ``(a, c)`` per channel to the comparagrams of consecutive exposures.

    Args:
        burst: ``(B, N, C, H, W)`` (or ``(N, C, H, W)``) registered frames on [0, 1], any order.
        exposure_times: ``(N,)`` or ``(B, N)``; only their ratios are used (Mann's model
            cannot separate ``k`` from ``a``, so the ratios must be known or estimated,
            e.g. with :func:`~srtorch.photometric.mitsunaga1999.crf_Mitsunaga1999`).
        iterations: L-BFGS iterations.
        valid: optional boolean mask broadcastable to the burst.
        levels: comparagram bins and table entries.
        low, high: cells with a level outside ``(low, high)`` are ignored.

    Returns:
        :class:`CameraResponse` with ``inverse_lut = f^-1`` in Mann's photoquantity
        units per unit exposure time, and ``.params`` ``(C, 2)`` = ``(a, c)``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> q = torch.exp(torch.rand(1, 1, 64, 64, generator=g) * 6 - 4)
        >>> E = torch.linspace(0, 60, 4096)
        >>> true = CameraResponse.from_response(E, mann_response(E, 1.2, 0.6)[None])
        >>> from srtorch.photometric.response import simulate_exposures
        >>> t = [0.25, 1.0, 4.0]
        >>> crf = crf_Mann2000(simulate_exposures(q, t, true, levels=None), t)
        >>> bool((crf.params[0] - torch.tensor([1.2, 0.6])).abs().max() < 0.05)
        True
    """
    burst, t = prepare_burst(burst, exposure_times)
    v = prepare_valid(valid, burst)
    B, N, C, H, W = burst.shape
    f64 = torch.float64
    dev = burst.device
    order = torch.argsort(t, dim=1)
    ar = torch.arange(B, device=dev)[:, None]
    bs = burst[ar, order]
    ts = t[ar, order].to(f64)
    vs = None if v is None else v[ar, order]
    lo = bs[:, :-1].reshape(-1, C, H, W)
    hi = bs[:, 1:].reshape(-1, C, H, W)
    m = None if vs is None else (vs[:, :-1] & vs[:, 1:]).reshape(-1, C, H, W)
    J = comparagram(lo, hi, levels, m).to(f64)  # (B (N-1), C, L, L)
    k = (ts[:, 1:] / ts[:, :-1]).reshape(-1)  # (B (N-1),)
    zl = torch.linspace(0, 1, levels, dtype=f64, device=dev)
    inside = (zl > low) & (zl < high)
    J = J * (inside[:, None] & inside[None, :]).to(f64)
    if bool((J.sum((0, 2, 3)) <= 0).any()):
        raise ValueError("crf_Mann2000: no pixel pairs unsaturated in two consecutive frames")
    Jn = J / J.sum((0, 2, 3), keepdim=True)
    u = zl.view(1, 1, levels, 1)
    vv = zl.view(1, 1, 1, levels)
    theta = torch.zeros(C, 2, dtype=f64, device=dev)
    theta[:, 1] = torch.log(torch.tensor(0.5, dtype=f64))  # a = 1, c = 0.5: a gamma-2 camera
    theta.requires_grad_(True)
    opt = torch.optim.LBFGS(
        [theta], lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe", tolerance_change=1e-14
    )
    kk = k.view(-1, 1, 1, 1)

    def closure() -> torch.Tensor:
        opt.zero_grad()
        a = torch.exp(theta[:, 0]).view(1, C, 1, 1)
        c = torch.exp(theta[:, 1]).view(1, C, 1, 1)
        pred = mann_comparametric(u.expand(1, C, levels, 1), kk, a, c)  # (BN, C, L, 1)
        loss = (Jn * (pred - vv) ** 2).sum()
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    a = torch.exp(theta.detach()[:, 0])
    c = torch.exp(theta.detach()[:, 1])
    zc = zl[None, :-1] ** (1.0 / c[:, None])
    g = (zc / (1 - zc)) ** (1.0 / a[:, None])  # (C, L-1)
    g_last = g[:, -1:] ** 2 / g[:, -2:-1].clamp_min(1e-300)
    g = torch.cat([g, g_last], 1)
    crf = CameraResponse(g.to(burst.dtype), t[0] if B == 1 else None, method="mann")
    crf.params = torch.stack([a, c], 1).to(burst.dtype)
    return crf
