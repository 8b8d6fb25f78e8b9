"""Debevec & Malik camera response recovery (dissertation eq. 1.11-1.14).

P. E. Debevec, J. Malik, "Recovering high dynamic range radiance maps from
photographs", SIGGRAPH 1997, doi:10.1145/258734.258884 (BIBLIOGRAPHY.bib: debevec1997).

With ``g = ln f^-1``, every sampled pixel ``i`` seen in frame ``j`` gives
``g(z_ij) = ln q_i + ln t_j`` (1.12). The response is the minimiser of

``O = sum_ij {w(z_ij) [g(z_ij) - ln q_i - ln t_j]}^2 + lambda sum_z [w(z) g''(z)]^2`` (1.13)

with ``g(z_mid) = 0`` fixing the scale. srtorch solves the normal equations of the
full problem exactly, eliminating the ``ln q_i`` (a diagonal block) by a Schur
complement, so that the solve is a ``K x K`` system per channel whatever the number
of samples: thousands of samples cost little. The matrices are assembled with
``bincount`` / ``scatter_add`` (no loops over pixels or frames).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from srtorch.photometric._common import prepare_burst, prepare_valid, sample_pixels
from srtorch.photometric.response import CameraResponse
from srtorch.photometric.weighting import certainty

__all__ = ["crf_Debevec1997"]


def crf_Debevec1997(
    burst: torch.Tensor,
    exposure_times: torch.Tensor | Sequence[float],
    *,
    smoothness: float = 50.0,
    samples: int = 4096,
    weight: str | Callable[[torch.Tensor], torch.Tensor] = "debevec",
    valid: torch.Tensor | None = None,
    levels: int = 256,
    generator: torch.Generator | None = None,
) -> CameraResponse:
    """Recover the inverse response ``g = ln f^-1`` per channel from a bracketed burst.

    Args:
        burst: ``(B, N, C, H, W)`` (or ``(N, C, H, W)``) registered frames on [0, 1],
            any order; all bursts are pooled (same camera).
        exposure_times: ``(N,)`` or ``(B, N)`` exposure times (seconds or any unit).
        smoothness: ``lambda`` of (1.13). The data term is divided by the number of
            observations per level (``P N / K``), so ``lambda`` does not depend on the
            number of samples; 10 to 100 suits 8-bit data.
        samples: pixel locations per burst, spread over the intensity levels.
        weight: certainty ``w(z)`` of (1.13) (name or callable; paper: ``"debevec"``).
        valid: optional boolean mask broadcastable to the burst (e.g. to exclude
            registration borders); masked observations get weight 0.
        levels: ``K``, number of intensity levels (256 for 8-bit frames).
        generator: randomness for the sample locations.

    Returns:
        :class:`CameraResponse` with ``inverse_lut = exp(g)`` (``g(mid) = 0``: exposure
        1 at mid-grey), in units where ``radiance * exposure_time = exp(g(z))``.

    Notes:
        The ``(K, K)`` normal equations are solved in float64 on the input's device
        (their condition number is too large for float32); the table is returned in
        the burst's dtype.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> q = torch.exp(torch.rand(1, 1, 32, 32, generator=g) * 6 - 4)
        >>> from srtorch.photometric.response import simulate_exposures
        >>> t = [0.25, 1.0, 4.0, 16.0]
        >>> crf = crf_Debevec1997(simulate_exposures(q, t, CameraResponse.gamma(2.2, 1)), t, generator=g)
        >>> z = torch.tensor([[[0.25, 0.75]]])
        >>> ratio = crf.inverse(z)[0, 0, 1] / crf.inverse(z)[0, 0, 0]    # true: 3^2.2 = 11.2
        >>> bool(abs(ratio / 3 ** 2.2 - 1) < 0.1)
        True
    """
    burst, t = prepare_burst(burst, exposure_times)
    valid = prepare_valid(valid, burst)
    B, N, C = burst.shape[:3]
    K = levels
    z, ok, bidx = sample_pixels(burst, valid, samples, generator, levels=K)
    P = z.shape[0]
    f64 = torch.float64
    dev = burst.device
    lt = torch.log(t.to(f64))[bidx]  # (P, N)
    w = certainty(z, weight).to(f64) * ok.to(f64)  # (P, N, C)
    w2 = w * w
    lev = torch.round(z.clamp(0, 1) * (K - 1)).long()  # (P, N, C)
    n_obs = (w > 0).sum((0, 1)).clamp_min(1).to(f64)  # (C,)
    s = K / n_obs  # data normalisation per channel
    w2 = w2 * s
    # per channel c: flatten (P, N) observations
    ch = torch.arange(C, device=dev)
    lev_c = lev.permute(2, 0, 1).reshape(C, -1)  # (C, P N)
    w2_c = w2.permute(2, 0, 1).reshape(C, -1)
    lt_c = lt.reshape(1, -1).expand(C, -1)
    i_c = torch.arange(P, device=dev).repeat_interleave(N).expand(C, -1)
    Gd = torch.zeros(C, K, dtype=f64, device=dev).scatter_add_(1, lev_c, w2_c)
    bg = torch.zeros(C, K, dtype=f64, device=dev).scatter_add_(1, lev_c, w2_c * lt_c)
    X = torch.zeros(C, K * P, dtype=f64, device=dev).scatter_add_(1, lev_c * P + i_c, -w2_c).view(C, K, P)
    D = w2.sum(1).T  # (C, P)
    bu = -(w2 * lt[:, :, None]).sum(1).T  # (C, P)
    Dinv = torch.where(D > 0, 1.0 / D.clamp_min(1e-300), torch.zeros_like(D))
    S = torch.diag_embed(Gd) - (X * Dinv[:, None, :]) @ X.transpose(1, 2)
    rhs = bg - (X @ (Dinv * bu)[:, :, None]).squeeze(-1)
    # smoothness lambda * sum_z [w(z) (g[z-1] - 2 g[z] + g[z+1])]^2, z = 1..K-2
    zk = torch.linspace(0, 1, K, dtype=burst.dtype, device=dev)
    wz = certainty(zk.expand(C, K)[:, None, :], weight).squeeze(1).to(f64)[:, 1:-1]  # (C, K-2)
    L = torch.zeros(K - 2, K, dtype=f64, device=dev)
    r = torch.arange(K - 2, device=dev)
    L[r, r] = 1.0
    L[r, r + 1] = -2.0
    L[r, r + 2] = 1.0
    WL = wz[:, :, None] * L  # (C, K-2, K)
    S = S + smoothness * WL.transpose(1, 2) @ WL
    S[:, K // 2, K // 2] += 1.0  # g(z_mid) = 0
    g = torch.linalg.solve(S, rhs[:, :, None]).squeeze(-1)  # (C, K)
    del ch
    return CameraResponse(torch.exp(g).to(burst.dtype), t[0] if B == 1 else None, method="debevec")
