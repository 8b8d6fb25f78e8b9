"""Mitsunaga & Nayar radiometric self-calibration: polynomial inverse response (1.15-1.20).

T. Mitsunaga, S. K. Nayar, "Radiometric self calibration", CVPR 1999,
doi:10.1109/CVPR.1999.786966 (BIBLIOGRAPHY.bib: mitsunaga1999).

The inverse response is a polynomial ``g(M) = sum_{k=0..K} c_k M^k`` (1.16) of the
normalised intensity ``M`` on [0, 1], with ``g(1) = 1``. Frames sorted by exposure,
consecutive ones relate by ``g(M_{p,j}) = R_j g(M_{p,j+1})`` with the exposure ratio
``R_j = e_j / e_{j+1}`` (1.17). The cost (1.18)

``O = sum_j sum_p [g(M_{p,j}) - R_j g(M_{p,j+1})]^2``

is linear in ``c`` for fixed ratios (solved with the constraint by a KKT system,
batched over channels); the ratios are then re-estimated from rough values as
``R_j = mean_p g(M_{p,j}) / g(M_{p,j+1})`` and the two steps alternate until the
ratios settle. The ratios are shared by the channels (one exposure per frame).
The self-calibration has the u-ambiguity (``g^u`` with ``R^u`` fits equally well):
srtorch fixes it by keeping the product of the ratios, i.e. the span
``t_max / t_min`` of the given (rough) times, so only the intermediate ratios move.
Only pixel pairs inside ``(5, 250) / 255`` in both frames, whose longer exposure is
brighter by ``min_rise`` at least, count.

The paper's cost (1.18) measures absolute errors of ``g`` with only ``g(1) = 1``
fixed, so it is also small for a ``g`` that is nearly 0 over the data and rises
steeply near 1: on long real brackets whose pixels are mostly dark (Memorial, 15
frames of ratio 2) the fit falls into that solution (the polynomial even decreases over
the dark levels, and the monotone table is then flat up to mid-grey). srtorch
therefore normalises ``g(0.5) = 1`` in the solve (``pin``; the table is rescaled to
``g(1) = 1`` afterwards), and drops pixel pairs stuck at the black floor or the
shoulder (``min_rise``), which only say ``g = 0``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from srtorch.photometric._common import prepare_burst, prepare_valid, sample_pixels
from srtorch.photometric.response import CameraResponse
from srtorch.photometric.weighting import certainty

__all__ = ["crf_Mitsunaga1999", "rough_exposure_times"]


def rough_exposure_times(
    burst: torch.Tensor, gamma: float = 2.2, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Rough relative exposure times of a bracket from mean brightness (no CRF needed).

    Each frame is compared with the next brighter one over the pixels unsaturated in
    both, assuming a ``gamma`` response: ``R = mean(z_j^gamma) / mean(z_{j+1}^gamma)``.
    The times are relative, with the frame of median exposure at 1.

    Args:
        burst: ``(B, N, C, H, W)`` or ``(N, C, H, W)`` frames on [0, 1], any order.
        gamma: assumed response exponent.
        valid: optional boolean mask broadcastable to the burst.

    Returns:
        ``(B, N)`` positive exposure times in the frames' order.

    Example:
        >>> q = torch.rand(1, 3, 16, 16)
        >>> from srtorch.photometric.response import simulate_exposures
        >>> burst = simulate_exposures(q, [1.0, 4.0, 2.0], CameraResponse.gamma(2.2))
        >>> t = rough_exposure_times(burst)
        >>> [round(float(x), 1) for x in t[0] / t[0, 0]]
        [1.0, 4.0, 2.0]
    """
    burst, _ = prepare_burst(burst, None)
    v = prepare_valid(valid, burst)
    B, N = burst.shape[:2]
    lin = burst.clamp(0, 1).pow(gamma)
    order = torch.argsort(burst.mean((2, 3, 4)), dim=1)  # (B, N) dark -> bright
    ar = torch.arange(B, device=burst.device)[:, None]
    zs = burst[ar, order]
    ls = lin[ar, order]
    ok = (zs > 5 / 255) & (zs < 250 / 255)
    if v is not None:
        ok = ok & v[ar, order]
    both = (ok[:, :-1] & ok[:, 1:]).to(lin.dtype)
    num = (ls[:, :-1] * both).sum((2, 3, 4))
    den = (ls[:, 1:] * both).sum((2, 3, 4))
    R = torch.where((num > 0) & (den > 0), num / den.clamp_min(1e-30), torch.full_like(num, 0.5))
    # e_{j+1} = e_j / R_j, cumulative in the sorted order
    log_e = torch.cat(
        [torch.zeros(B, 1, dtype=lin.dtype, device=lin.device), torch.cumsum(-torch.log(R), 1)], 1
    )
    log_e = log_e - log_e[:, N // 2 : N // 2 + 1]
    out = torch.empty_like(log_e)
    out.scatter_(1, order, log_e)
    return torch.exp(out)


def _powers(M: torch.Tensor, K: int) -> torch.Tensor:
    return M[..., None] ** torch.arange(K + 1, device=M.device, dtype=M.dtype)


def crf_Mitsunaga1999(
    burst: torch.Tensor,
    exposure_times: torch.Tensor | Sequence[float] | None = None,
    *,
    order: int = 6,
    refine_ratios: bool | None = None,
    iterations: int = 100,
    tol: float = 1e-5,
    samples: int = 8192,
    valid: torch.Tensor | None = None,
    levels: int = 256,
    relative: bool = False,
    irls: int = 5,
    weight: str | None = None,
    pin: float = 0.5,
    min_rise: float = 2.0 / 255.0,
    generator: torch.Generator | None = None,
) -> CameraResponse:
    """Polynomial inverse response and exposure ratios from a bracket (Mitsunaga & Nayar 1999).

    Args:
        burst: ``(B, N, C, H, W)`` (or ``(N, C, H, W)``) registered frames on [0, 1], any order.
        exposure_times: ``(N,)`` or ``(B, N)`` rough (or exact) exposure times; ``None``:
            estimated by :func:`rough_exposure_times`.
        order: polynomial order ``K``.
        refine_ratios: re-estimate the exposure ratios from the rough values (the
            method's point); ``False``: the given times are exact and only ``c`` is
            fitted. Default (``None``): refine only when ``exposure_times`` is ``None``
            (the linear cost drifts along the u-ambiguity when the data leave it free,
            so given times are trusted unless asked otherwise).
        iterations: maximum alternations; stop when ratios change less than ``tol``
            (relative).
        samples: pixel locations per burst.
        valid: optional boolean mask broadcastable to the burst.
        levels: ``K`` table entries of the result.
        pin: normalisation ``g(pin) = 1`` of the linear fit (the paper: ``pin = 1``); the
            table is reported with ``g(1) = 1`` either way. The paper's normalisation lets
            the absolute cost (1.18) fall into a degenerate minimum on long brackets whose
            pixels are mostly dark: a ``g`` about 0 over the data that rises only near
            ``M = 1`` (on Memorial the polynomial even decreases over the dark levels and
            the monotone table is flat up to mid-grey). Pinning mid-grey rules it out.
        relative: divide each pair's residual by ``g(M_a)`` (iteratively reweighted
            from ``g = M^2.2``, ``irls`` steps per alternation): relative errors.
        irls: reweighting steps per alternation when ``relative``.
        weight: optional certainty name; each pair is then weighted by
            ``(w(M_a) w(M_b))^2`` (``None``: the paper's unweighted cost).
        min_rise: a pixel pair counts only where the longer exposure is brighter by at
            least this much (excludes pixels stuck at the black floor or the shoulder,
            which only say ``g = 0``).
        generator: randomness for the samples.

    Returns:
        :class:`CameraResponse` with ``g(1) = 1``; its ``exposure_times`` are the refined
        times (``(N,)`` for one burst, in the frames' order), scaled to the geometric mean
        of the given ones: ``radiance * exposure_times[j] = g(z_j)``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> q = torch.exp(torch.rand(1, 3, 32, 32, generator=g) * 6 - 4)
        >>> from srtorch.photometric.response import simulate_exposures
        >>> t = torch.tensor([0.25, 1.0, 4.0, 16.0])
        >>> rough = t * torch.tensor([1.0, 1.2, 0.8, 1.0])                # nominal times, 20% off
        >>> burst = simulate_exposures(q, t, CameraResponse.gamma(2.2))
        >>> crf = crf_Mitsunaga1999(burst, rough, refine_ratios=True, generator=g)
        >>> r = crf.exposure_times / crf.exposure_times[0]
        >>> bool(((r / (t / t[0]) - 1).abs() < 0.05).all())
        True
    """
    burst, t = prepare_burst(burst, exposure_times)
    v = prepare_valid(valid, burst)
    if refine_ratios is None:
        refine_ratios = t is None
    if t is None:
        t = rough_exposure_times(burst, valid=v)
    B, N, C = burst.shape[:3]
    f64 = torch.float64
    dev = burst.device
    # sort each burst by exposure
    order_idx = torch.argsort(t, dim=1)
    ar = torch.arange(B, device=dev)[:, None]
    bs = burst[ar, order_idx]
    ts = t[ar, order_idx].to(f64)
    vs = None if v is None else v[ar, order_idx]
    M, ok, bidx = sample_pixels(bs, vs, samples, generator, levels=levels)
    M = M.to(f64)
    good = ok & (M > 5 / 255) & (M < 250 / 255)
    # a pair counts only if the longer exposure is visibly brighter: pixels stuck at the
    # black floor (film base, black level) or at the shoulder in both frames say g(M) = R g(M)
    # with R < 1, i.e. g = 0 there, which wrecks the polynomial
    rising = (M[:, 1:] - M[:, :-1]) >= min_rise
    wpair = (good[:, :-1] & good[:, 1:] & rising).to(f64)  # (P, N-1, C)
    if bool((wpair.sum((0, 1)) <= 0).any()):
        raise ValueError("crf_Mitsunaga1999: no pixel pairs unsaturated in two consecutive frames")
    if weight is None:
        wcert = torch.ones_like(wpair)
    else:
        cz = certainty(M, weight).to(f64)
        wcert = (cz[:, :-1] * cz[:, 1:]) ** 2
    logR0 = torch.log(ts[:, :-1] / ts[:, 1:])  # (B, N-1)
    logR = logR0.clone()
    Pa = _powers(M[:, :-1], order)  # (P, N-1, C, K+1)
    Pb = _powers(M[:, 1:], order)
    # normalisation: g(pin) = 1 (the paper: pin = 1); pinning mid-grey rules out the
    # degenerate solution that is ~0 over the data and rises only near M = 1
    ones = torch.tensor(float(pin), dtype=f64, device=dev) ** torch.arange(order + 1, device=dev)
    ones = ones.to(f64).view(1, order + 1, 1).expand(C, -1, -1)
    kkt = torch.zeros(C, order + 2, order + 2, dtype=f64, device=dev)
    kkt[:, : order + 1, order + 1 :] = ones
    kkt[:, order + 1 :, : order + 1] = ones.transpose(1, 2)
    rhs = torch.zeros(C, order + 2, 1, dtype=f64, device=dev)
    rhs[:, -1] = 1.0
    c = None
    for _ in range(iterations):
        R = torch.exp(logR)[bidx]  # (P, N-1)
        d = Pa - R[:, :, None, None] * Pb  # (P, N-1, C, K+1)
        dc = d.permute(2, 0, 1, 3).reshape(C, -1, order + 1)  # (C, P (N-1), K+1)
        for _ in range(irls if relative else 1):
            wp = wpair
            if relative:  # residuals relative to g(M_a): weights 1 / g_prev(M_a)^2
                ga_prev = M[:, :-1] ** 2.2 if c is None else (Pa * c).sum(-1)
                wp = wpair / ga_prev.clamp_min(1e-3) ** 2
            wp = wp * wcert
            wc = wp.permute(2, 0, 1).reshape(C, -1, 1)
            A = (dc * wc).transpose(1, 2) @ dc / wc.sum(1, keepdim=True)
            kkt[:, : order + 1, : order + 1] = A
            c = torch.linalg.solve(kkt, rhs)[:, : order + 1, 0]  # (C, K+1)
        if not refine_ratios:
            break
        ga = (Pa * c).sum(-1)  # (P, N-1, C)
        gb = (Pb * c).sum(-1)
        use = wpair * ((ga > 0) & (gb > 0)).to(f64)
        ratio = torch.log(ga.clamp_min(1e-12) / gb.clamp_min(1e-12))
        # per burst and frame pair, pooled over pixels and channels
        num = torch.zeros(B, N - 1, dtype=f64, device=dev).index_add_(0, bidx, (ratio * use).sum(-1))
        den = torch.zeros(B, N - 1, dtype=f64, device=dev).index_add_(0, bidx, use.sum(-1))
        new = torch.where(den > 0, num / den.clamp_min(1e-12), logR)
        # u-ambiguity (g^u, R^u fit equally well): keep the total log ratio of the given times
        new = new * (logR0.sum(1, keepdim=True) / new.sum(1, keepdim=True).clamp_max(-1e-12))
        done = bool(((new - logR).abs() < tol).all())
        logR = new
        if done:
            break
    # exposures in sorted order, then geometric mean matched to the given times
    log_e = torch.cat([torch.zeros(B, 1, dtype=f64, device=dev), torch.cumsum(-logR, 1)], 1)
    log_e = log_e - log_e.mean(1, keepdim=True) + torch.log(ts).mean(1, keepdim=True)
    e = torch.empty_like(log_e)
    e.scatter_(1, order_idx, torch.exp(log_e))
    zk = torch.linspace(0, 1, levels, dtype=f64, device=dev)
    g = (_powers(zk, order)[None] * c[:, None, :]).sum(-1)  # (C, levels)
    g = g / g[:, -1:].abs().clamp_min(1e-300)  # report g(1) = 1 whatever the pin
    g = g.clamp_min(0)
    return CameraResponse(g.to(burst.dtype), e[0].to(burst.dtype) if B == 1 else None, method="mitsunaga")
