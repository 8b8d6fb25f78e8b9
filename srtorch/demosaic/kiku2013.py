"""Residual interpolation (RI) of Kiku, Monno, Tanaka and Okutomi.

Reference:
    D. Kiku, Y. Monno, M. Tanaka, M. Okutomi, "Residual interpolation for color image
    demosaicking", IEEE ICIP 2013, 2304-2308, doi:10.1109/ICIP.2013.6738475 (key ``Kiku2013``).
    Parameters and layout as in the authors' released code and its description in
    Q. Jin, Y. Guo, J.-M. Morel, G. Facciolo, "A mathematical analysis and implementation of
    residual interpolation demosaicking algorithms", IPOL 11, 234-283, 2021,
    doi:10.5201/ipol.2021.358 (key ``Jin2021``).

Instead of interpolating colour differences (``G - R``), RI interpolates *residuals*: a
tentative estimate of the missing colour is made by a guided filter (the sampled colour is
fitted as ``a I + b`` of a guide ``I`` in every window, on the samples only), and only the
residual ``sample - tentative`` - much smoother than the colour difference - is
interpolated linearly and added back.

* Green: along rows (columns), the 2-tap linear interpolation of the mosaic gives full
  G and R (B) guides; each colour is estimated from the other by a masked guided filter
  (11x1 window), residuals interpolated along the row; the horizontal and vertical colour
  differences are combined with the inverse-gradient weights of GBTF (Pekkucuksen and
  Altunbasak 2010): 5x5 sums of the colour-difference gradients, taken 2 pixels to the
  north / south / east / west, one-sided smoothing of each difference over 5 pixels: Gaussian
  with ``sigma`` (authors' code: 1 for the IMAX/McMaster set, 1e8 - flat - for Kodak; the
  default here is :data:`SIGMA` = 1e8, confirmed on CBSD68: see below).
* Red and blue: guided upsampling of the samples with the interpolated green as guide
  (11x11 window), bilinear interpolation of the residuals.

Directional smoothing ``sigma`` (issue 17): with ``sigma = 1`` RI gives 38.64 dB on Kodak-24
and 36.99 on CBSD68; with the authors' Kodak setting ``sigma = 1e8`` 40.03 and 39.01 (RGGB,
8-bit, 10-px border; MLRI 38.92 / 37.19 -> 40.30 / 39.12). The authors' code says which
to use per set (1 for IMAX, 1e8 for Kodak); the flat one is the default here because it wins
on both natural-photo sets (benchmarks/results/demosaic.md).

Implementation: each directional step is written for rows and run on the transposed image
for columns; the four row problems (R from G, G from R, B from G, G from B) are one stacked
guided filter whose window statistics come from two merged planes (the samples of the four
colour lattices do not overlap: :func:`~srtorch.demosaic._residual.lattice_guided_filter`), RI's
row-only windows on two planes instead of four; the whole method runs in cache-sized strips of
rows at one thread (exact: local, with the halos of ``_HALO``). The
intermediate clipping to [0, 255] of the authors' code is left out (srtorch methods are not
clipped).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from srtorch.demosaic._common import check_mosaic, in_strips, masks_for
from srtorch.demosaic._residual import (
    hfilter,
    lattice_guided_filter,
    masked_guided_filter,
    transposed,
    vfilter,
)

__all__ = ["SIGMA", "demosaic_Kiku2013", "green_residual", "red_blue_residual"]

_LINEAR = [0.0, 0.5]  # [1/2, 0, 1/2]: neighbours of the same colour along a row
_LAP1 = [2.0, 0.0, -1.0]  # [-1, 0, 2, 0, -1]: same-colour Laplacian along a row

#: per-method green settings: window radii (x, y) of the row fit, GBTF weight window and offset.
_GREEN = {"ri": {"r": (5, 0), "box": 2, "offset": 2}, "mlri": {"r": (3, 3), "box": 1, "offset": 1}}


def _row_masks(m: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """``mR, mGr, mB, mGb`` (``(1, 1, H, W)``): green split by the colour of its row."""
    mr, mg, mb = m[:, 0:1], m[:, 1:2], m[:, 2:3]
    red_rows = mr.amax(dim=-1, keepdim=True)
    mgr = mg * red_rows
    return mr, mgr, mb, mg - mgr


def _row_colour_difference(z: torch.Tensor, m: torch.Tensor, kind: str, rx: int, ry: int) -> torch.Tensor:
    """Row-wise RI / MLRI estimate of ``G - C`` at every pixel (``C`` the row's other colour)."""
    mr, mgr, mb, mgb = _row_masks(m)
    raw = hfilter(z, _LINEAR)
    g_guide = z * (mgr + mgb) + raw * (mr + mb)
    if ry == 0:
        # windows within one row: a red row holds only R and Gr samples, a blue row B and Gb, so
        # "C from G" (R, B) and "G from C" (Gr, Gb) are each one plane - the same fits, half the work
        mc, mg = mr + mb, mgr + mgb
        I = torch.cat([g_guide, z * mc + raw * mg], dim=1)
        M = torch.cat([mc, mg], dim=1)
        masks = ((0, mg), (1, mc))  # C at G sites, G at C sites
    else:
        I = torch.cat([g_guide, z * mr + raw * mgr, g_guide, z * mb + raw * mgb], dim=1)
        M = torch.cat([mr, mgr, mb, mgb], dim=1)  # samples of R, Gr, B, Gb
        masks = ((0, mgr), (1, mr), (2, mgb), (3, mb))
    p = z * M
    # the guide at the samples of each channel is `raw` (interpolated G at R / B, interpolated R / B
    # at G) and the input the mosaic: the window statistics come from these two merged planes
    lap = {}
    if kind == "mlri":
        lap = {"lap_i_s": hfilter(raw, _LAP1), "lap_p_s": hfilter(z, _LAP1)}
    t = lattice_guided_filter(I, M, raw, z, rx, ry, kind=kind, **lap)
    est = t + hfilter((p - t) * M, _LINEAR)  # R at Gr, G at R, B at Gb, G at B (where needed)
    d = z * (mgr + mgb) - z * (mr + mb)
    for c, where in masks:  # + G at C sites, - C at G sites
        d = d + est[:, c : c + 1] * where if c % 2 else d - est[:, c : c + 1] * where
    return d


def _shift(x: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """``x`` at ``i + k`` along ``dim`` (reflect padding)."""
    a = abs(k)
    pad = (a, a, 0, 0) if dim == -1 else (0, 0, a, a)
    return F.pad(x, pad, mode="reflect").narrow(dim, a + k, x.shape[dim])


def _one_sided(x: torch.Tensor, sigma: float, sign: int, dim: int) -> torch.Tensor:
    """Gaussian-weighted mean of ``x`` at ``i, i + sign, ..., i + 4 sign`` along ``dim``."""
    w = [math.exp(-(k * k) / (2 * sigma * sigma)) for k in range(5)]
    s = sum(w)
    pad = (4, 4, 0, 0) if dim == -1 else (0, 0, 4, 4)
    xp = F.pad(x, pad, mode="reflect")
    n = x.shape[dim]
    out = xp.narrow(dim, 4, n) * (w[0] / s)
    for k in range(1, 5):
        out = out.add_(xp.narrow(dim, 4 + sign * k, n), alpha=w[k] / s)
    return out


#: one-sided smoothing sigma of the directional colour differences: the authors' Kodak setting
#: (their code: "For Kodak image data set, 1e8 works well"; 1 for IMAX), i.e. a flat 5-tap mean.
SIGMA = 1e8


def green_residual(
    mosaic: torch.Tensor, pattern: str, kind: str = "ri", sigma: float = SIGMA
) -> torch.Tensor:
    """Green plane by RI (``kind="ri"``) or MLRI (``"mlri"``) with GBTF direction weights.

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic.
        pattern: CFA pattern.
        kind: ``"ri"`` (Kiku et al. 2013) or ``"mlri"`` (Kiku et al. 2014).
        sigma: spatial sigma of the one-sided smoothing of the colour differences
            (:data:`SIGMA` = 1e8: flat; the authors' IMAX setting is 1).

    Returns:
        ``(B, 1, H, W)`` green; the green samples are kept.

    Example:
        >>> g = green_residual(torch.full((1, 1, 8, 8), 0.5), "RGGB")
        >>> bool(torch.allclose(g, torch.full_like(g, 0.5)))
        True
    """
    s = _GREEN[kind]
    m = masks_for(mosaic, pattern)
    rx, ry = s["r"]
    d_h = _row_colour_difference(mosaic, m, kind, rx, ry)
    d_v = transposed(lambda zt, mt: _row_colour_difference(zt, mt, kind, rx, ry), mosaic, m)
    # GBTF weights: window sums of the colour-difference gradients, looked up off-centre
    k = s["box"]
    ones = [1.0] * (k + 1)
    w_h = hfilter(vfilter((_shift(d_h, 1, -1) - _shift(d_h, -1, -1)).abs(), ones), ones)
    w_v = hfilter(vfilter((_shift(d_v, 1, -2) - _shift(d_v, -1, -2)).abs(), ones), ones)
    o = s["offset"]
    tiny = 1e-32
    ww, we = 1 / (_shift(w_h, -o, -1) ** 2 + tiny), 1 / (_shift(w_h, o, -1) ** 2 + tiny)
    wn, ws = 1 / (_shift(w_v, -o, -2) ** 2 + tiny), 1 / (_shift(w_v, o, -2) ** 2 + tiny)
    d = (
        ww * _one_sided(d_h, sigma, -1, -1)
        + we * _one_sided(d_h, sigma, 1, -1)
        + wn * _one_sided(d_v, sigma, -1, -2)
        + ws * _one_sided(d_v, sigma, 1, -2)
    ) / (ww + we + wn + ws)
    return torch.where(m[:, 1:2] > 0, mosaic, mosaic + d)


_LAP2_HALF = [2.0, 0.0, -1.0]  # with the same along columns: 4 x - x(+-2, 0) - x(0, +-2)
_BILINEAR = [1.0, 0.5]  # [1/2, 1, 1/2] along rows and columns: bilinear on the R (B) lattice


def red_blue_residual(
    mosaic: torch.Tensor,
    green: torch.Tensor,
    pattern: str,
    kind: str = "ri",
    radius: int = 5,
    *,
    weighted: bool = False,
    eps: float = 0.0,
    residual_taps: list[float] | None = None,
) -> torch.Tensor:
    """Red and blue by guided upsampling of their samples with ``green`` as the guide.

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic.
        green: ``(B, 1, H, W)`` full green plane.
        pattern: CFA pattern.
        kind: ``"ri"`` or ``"mlri"`` fit.
        radius: window radius (5: 11x11).
        weighted: inverse-RMS weighting of the coefficients (Monno et al. 2015).
        eps: guided-filter regularisation.
        residual_taps: symmetric half-taps of the separable residual interpolation
            (default bilinear ``[1, 0.5]``).

    Returns:
        ``(B, 3, H, W)`` image (R, green, B); the samples are kept.
    """
    m = masks_for(mosaic, pattern)
    M = m[:, 0::2]
    p = mosaic * M
    I = green.expand_as(p)
    lap_of = lambda x: hfilter(x, _LAP2_HALF) + vfilter(x, _LAP2_HALF)  # noqa: E731
    if not weighted and eps == 0.0:
        # R and B samples are disjoint lattices: window statistics from the merged planes (the
        # Laplacian's taps stay on the lattice, so the merged Laplacians are the channels')
        lap = {"lap_i_s": lap_of(green), "lap_p_s": lap_of(mosaic)} if kind == "mlri" else {}
        t = lattice_guided_filter(I, M, green, mosaic, radius, radius, kind=kind, **lap)
    else:
        lap = {"lap_I": lap_of(I * M), "lap_p": lap_of(p)} if kind == "mlri" else {}
        t = masked_guided_filter(
            I,
            p,
            M,
            radius,
            radius,
            kind=kind,
            eps=eps,
            weighted=weighted,
            floor=not weighted,
            separable=True,
            **lap,
        )
    taps = _BILINEAR if residual_taps is None else residual_taps
    rb = t + hfilter(vfilter((p - t) * M, taps), taps)
    return torch.cat([rb[:, 0:1], green, rb[:, 1:2]], dim=1)


def demosaic_Kiku2013(mosaic: torch.Tensor, pattern: str = "RGGB", *, sigma: float = SIGMA) -> torch.Tensor:
    """Demosaic by residual interpolation (RI, Kiku et al. 2013).

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``; pattern named by its top-left 2x2 block; samples
        kept; not clipped; device and dtype follow the input.

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic, ``H, W >= 5``.
        pattern: CFA pattern.
        sigma: sigma of the one-sided smoothing of the colour differences (:data:`SIGMA` =
            1e8, the authors' Kodak setting; their IMAX setting: 1).

    Returns:
        ``(B, 3, H, W)`` image.

    Example:
        >>> z = torch.full((1, 1, 6, 7), 0.3)
        >>> bool(torch.allclose(demosaic_Kiku2013(z), torch.full((1, 3, 6, 7), 0.3)))
        True
    """
    check_mosaic(mosaic)
    return residual_demosaic(mosaic, pattern, "ri", sigma)


#: rows each output row of :func:`green_residual` and :func:`red_blue_residual` depends on (RI, MLRI;
#: checked by a test: strips with these halos give the whole-image result).
_HALO = {"ri": (18, 12), "mlri": (14, 14)}
#: pixels per strip (~128 rows of a 1024-wide image: on a contended 2-core machine 1.2-1.3x
#: faster than 64 rows, 256 rows slower again for MLRI).
STRIP = 1 << 17
#: strips at more than one thread too (off: :func:`~srtorch.demosaic._common.in_strips`' rule, one
#: pass on the whole image; measured on a contended machine strips at 2 threads were 6x slower;
#: ``benchmarks.demosaic_speed`` has a row with it on, for a quiet machine's verdict).
STRIPS_AT_ANY_THREADS = False


def residual_demosaic(mosaic: torch.Tensor, pattern: str, kind: str, sigma: float = SIGMA) -> torch.Tensor:
    """RI (``kind="ri"``) or MLRI (``"mlri"``): green, then red and blue, in cache-sized strips.

    Both steps are local (each output row depends on at most ``_HALO`` rows on either side), so
    :func:`~srtorch.demosaic._common.in_strips` gives exactly the whole-image result.
    """
    h, w = mosaic.shape[-2:]
    n_strips = max(1, math.ceil(h / max(STRIP // w, 8)))
    rows = math.ceil(h / n_strips)  # equal strips: no thin last one (each strip costs ~1000 op calls)
    opts = {"pixels": (rows + rows % 2) * w, "any_threads": STRIPS_AT_ANY_THREADS}
    h_g, h_rb = _HALO[kind]
    g = in_strips(lambda z: green_residual(z, pattern, kind, sigma), [mosaic], h_g, **opts)
    return in_strips(lambda z, gg: red_blue_residual(z, gg, pattern, kind), [mosaic, g], h_rb, **opts)
