"""Building blocks of residual interpolation (RI, MLRI, ARI): masked guided filters, directional passes.

Convention:
    Planes are ``(B, C, H, W)`` stacks; every directional step is written for rows (the
    horizontal direction) and the vertical one runs on the transposed image (a transposed
    Bayer mosaic is a Bayer mosaic: RGGB stays RGGB, GRBG becomes GBRG), so each filter is
    written once. Local statistics are window sums with the window clipped to the image
    (zero padding, normalised by the number of pixels or samples inside), other filters use
    ``reflect`` padding (keeps the Bayer parity). Values on the 0..1 scale.

The masked guided filter fits, in every window, ``p ~ a I + b`` on the pixels where the
mask ``M`` is set (the samples of ``p``'s colour) and returns ``mean(a) I + mean(b)``
(He et al.'s guided filter restricted to the samples, Kiku et al. 2013). Two fits:

* ``"ri"`` (Kiku et al. 2013): least squares on the intensities, ``a = cov(I, p) / var(I)``;
* ``"mlri"`` (Kiku et al. 2014): ``a`` minimises the Laplacian energy of the residual,
  ``a = sum(lap(I) lap(p)) / sum(lap(I)^2)``, with the Laplacians over same-colour samples;
  ``b = mean(p) - a mean(I)`` in both.

The window sums are doubling partial sums (about ``2 log2`` of the window's width additions
per pixel and axis; ARI grows its windows up to 45x23 pixels), several products summed in one
batched call on one zero-padded buffer.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from srtorch.demosaic._common import sym_valid

__all__ = [
    "box_sum",
    "box_sum_padded",
    "count",
    "guided_fit",
    "lattice_guided_filter",
    "lattice_sums",
    "phases_of",
    "hfilter",
    "masked_guided_filter",
    "transposed",
]

#: floor of the guide's (Laplacian) variance: 1e-5 * 255^2 on the 0..255 scale of the papers' code.
VAR_FLOOR = 1e-5
#: floor of the fit's RMS residual in the weighted coefficient average (Monno et al.'s code).
RMS_FLOOR = 1e-3


def _run_sum(
    x: torch.Tensor, n: int, dim: int, step: int = 1, start: int = 0, length: int | None = None, pows=None
) -> torch.Tensor:
    """Sums of ``n`` consecutive entries along ``dim`` ('valid': ``n - 1`` shorter).

    Doubling: partial sums over 2, 4, 8, ... entries, then the binary digits of ``n`` - about
    ``2 log2(n)`` additions per entry whatever ``n`` (a direct sum takes ``n - 1``, cumulative
    sums are slow on the CPU along rows and lose precision in float32 on long rows).
    ``step`` > 1: every ``step``-th entry (dilated sums); ``start``, ``length``: the sums of the
    entries ``start + i, start + i + step, ...`` for ``i < length``; ``pows`` (a list, filled on the
    first call) shares the partial sums between calls on the same ``x``.
    """
    if length is None:
        length = x.shape[dim] - start - (n - 1) * step
    if n == 1:
        return x.narrow(dim, start, length)
    pows = [x] if pows is None else pows
    if not pows:
        pows.append(x)
    while 1 << len(pows) <= n:
        c, p = pows[-1], 1 << (len(pows) - 1)
        m = c.shape[dim] - p * step
        pows.append(c.narrow(dim, 0, m) + c.narrow(dim, p * step, m))
    top = n.bit_length() - 1
    out = None
    off = start
    for j in range(top, -1, -1):
        if n & (1 << j):
            term = pows[j].narrow(dim, off, length)
            if out is None:
                out = term
            elif off == start + (1 << top) * step:  # second term: a fresh buffer (the first is a view)
                out = out + term
            else:
                out.add_(term)
            off += (1 << j) * step
    return out


def box_sum_padded(xp: torch.Tensor, rx: int, ry: int) -> torch.Tensor:
    """:func:`box_sum` of the tensor that ``xp`` holds with ``(rx, rx, ry, ry)`` zeros around it."""
    return _run_sum(_run_sum(xp, 2 * rx + 1, -1), 2 * ry + 1, -2)


def box_sum(x: torch.Tensor, rx: int, ry: int) -> torch.Tensor:
    """Sums over ``(2 ry + 1) x (2 rx + 1)`` windows clipped to the image (zero padding)."""
    if rx == 0 and ry == 0:
        return x.clone()
    return box_sum_padded(F.pad(x, (rx, rx, ry, ry)), rx, ry)


def count(M: torch.Tensor, rx: int, ry: int, separable: bool = False) -> torch.Tensor:
    """:func:`box_sum` of a 0/1 mask; ``separable``: ``M`` is the outer product of its row and
    column profiles (a CFA lattice, whole rows), whose window sums are products of 1-D sums."""
    if separable:
        rows, cols = M.amax(dim=-1, keepdim=True), M.amax(dim=-2, keepdim=True)
        return box_sum(rows, 0, ry) * box_sum(cols, rx, 0)
    return box_sum(M, rx, ry)


def _parity_sums(x: torch.Tensor, r: int, dim: int, length: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Sums over the even and over the odd offsets ``k`` in ``[-r, r]`` along ``dim`` of ``x``
    (zero-padded by ``r`` before), ``length`` outputs each; odd is None for ``r = 0``."""
    if r == 0:
        return x.narrow(dim, 0, length), None
    pows: list = []
    even = _run_sum(x, 2 * (r // 2) + 1, dim, 2, r - 2 * (r // 2), length, pows)
    odd = _run_sum(x, 2 * ((r + 1) // 2), dim, 2, 1 - r % 2, length, pows)
    return even, odd


def _parity_planes(q: torch.Tensor, rx: int, ry: int) -> dict:
    """Window sums of ``q`` (``(..., H, W)``) over the offsets of each parity: ``{(dy, dx): sums}``,
    each ``(..., H2, W2)`` with ``H, W`` rounded up to even (the extra row / column: zero input)."""
    h, w = q.shape[-2:]
    h2, w2 = h + h % 2, w + w % 2
    qp = F.pad(q, (rx, rx + w2 - w, ry, ry + h2 - h))
    ex, ox = _parity_sums(qp, rx, -1, w2)
    planes = {}
    for dx, sx in ((0, ex), (1, ox)):
        if sx is None:
            continue
        ey, oy = _parity_sums(sx, ry, -2, h2)
        planes[(0, dx)] = ey
        if oy is not None:
            planes[(1, dx)] = oy
    return planes


def _selection(phases: list, ry: int) -> dict:
    """``{(c, a, b): (dy, dx)}``: the parity plane that holds channel ``c``'s sums at the pixels of
    phase ``(a, b)`` (channels with no sample on the row of an ``ry = 0`` window are left out)."""
    sel = {}
    for c, ph in enumerate(phases):
        for a in (0, 1):
            row = [p for p in ph if ry > 0 or p[0] == a]
            if not row and ry == 0:
                continue  # no sample of this channel on the row: zero sums
            if len(row) != 1:
                raise ValueError("lattice sums: one sample phase per channel (two, one per row, with ry = 0)")
            py, px = row[0]
            for b in (0, 1):
                sel[(c, a, b)] = ((a - py) % 2, (b - px) % 2)
    return sel


def _gather(planes: dict, sel: dict, out: torch.Tensor) -> None:
    """Write the parity planes (``(..., 1, H2, W2)``) into ``out`` (``(..., C, H2, W2)``, zeros) by
    channel, as :func:`_selection` says."""
    h2, w2 = out.shape[-2:]
    o = out.unflatten(-2, (h2 // 2, 2)).unflatten(-1, (w2 // 2, 2))
    for (c, a, b), key in sel.items():
        if key in planes:
            src = planes[key].unflatten(-2, (h2 // 2, 2)).unflatten(-1, (w2 // 2, 2))
            o[..., c, :, a, :, b] = src[..., 0, :, a, :, b]


def lattice_sums(q: torch.Tensor, phases: list, rx: int, ry: int) -> torch.Tensor:
    """Window sums of ``q`` over the samples of each of several CFA lattices, from one plane.

    ``q`` holds, at each pixel, the value of whichever channel samples that pixel (the planes of
    several disjoint lattices merged into one). For channel ``c`` with the 2x2 phases
    ``phases[c]`` (a list of ``(row, col)`` parities of its samples in a 2x2 block), the result's
    channel ``c`` is the sum of ``q`` over the window's pixels of that lattice, i.e.
    ``box_sum(q * M_c, rx, ry)``. The sums over even and odd offsets along each axis are computed
    once for all channels (a window sum over a quarter of the pixels, for all four lattices at
    once: about a quarter of the work of four masked window sums). A channel with two phases
    (one per row parity) needs ``ry = 0``.

    Args:
        q: ``(..., 1, H, W)`` merged plane.
        phases: per output channel, its sample phases.
        rx, ry: window radii.

    Returns:
        ``(..., C, H, W)``.
    """
    h, w = q.shape[-2:]
    planes = _parity_planes(q, rx, ry)
    out = q.new_zeros((*q.shape[:-3], len(phases), h + h % 2, w + w % 2))
    _gather(planes, _selection(phases, ry), out)
    return out[..., :h, :w]


def phases_of(M: torch.Tensor) -> list:
    """The 2x2 sample phases ``[(row, col), ...]`` of every channel of a periodic CFA mask."""
    block = M.reshape(-1, *M.shape[-3:])[0, :, :2, :2].tolist()
    return [[(a, b) for a in (0, 1) for b in (0, 1) if blk[a][b] > 0] for blk in block]


def lattice_guided_filter(
    I: torch.Tensor,
    M: torch.Tensor,
    i_s: torch.Tensor,
    p_s: torch.Tensor,
    rx: int,
    ry: int,
    *,
    kind: str = "ri",
    lap_i_s: torch.Tensor | None = None,
    lap_p_s: torch.Tensor | None = None,
) -> torch.Tensor:
    """:func:`masked_guided_filter` (uniform coefficient average, variance floor, ``eps = 0``)
    when every mask channel is one CFA lattice (or, with ``ry = 0``, one lattice per row) and
    the channels' samples are disjoint: the window statistics from merged planes.

    Args:
        I: ``(B, C, H, W)`` guides (dense: the coefficients are applied to them).
        M: ``(1, C, H, W)`` masks.
        i_s, p_s: ``(B, 1, H, W)``: at every sample, the guide and the input of the channel
            that samples the pixel (``sum_c I_c M_c`` and ``sum_c p_c M_c``).
        kind: ``"ri"`` or ``"mlri"`` (then ``lap_i_s``, ``lap_p_s``: the merged Laplacians).

    Returns:
        ``(B, C, H, W)``, equal to ``masked_guided_filter(I, p, M, rx, ry, kind=kind, ...)``.
    """
    if kind == "mlri":
        q = [i_s, p_s, lap_i_s * lap_p_s, lap_i_s * lap_i_s]
    else:
        q = [i_s, p_s, i_s * p_s, i_s * i_s]
    h, w = I.shape[-2:]
    # statistics and coefficients computed per parity plane (each pixel's plane (dy, dx) holds the
    # sums of the channel whose samples lie at offsets of that parity), then sorted into channels
    stats = _parity_planes(torch.stack(q), rx, ry)
    counts = _parity_planes(torch.ones_like(i_s[:1, :1]), rx, ry)
    coef = {}
    for key, st in stats.items():
        s_i, s_p, s_ip, s_ii = st.unbind(0)
        n = counts[key].clamp_min(1.0)
        mean_I, mean_p = s_i / n, s_p / n
        if kind == "mlri":
            cross, var = s_ip / n, s_ii / n
        else:
            cross = s_ip / n - mean_I * mean_p
            var = s_ii / n - mean_I * mean_I
        a = cross / var.clamp_min(VAR_FLOOR)
        coef[key] = torch.stack([a, mean_p - a * mean_I])
    # the coefficients, by channel, straight into the zero-padded buffer of their window sums
    h2, w2 = h + h % 2, w + w % 2
    buf = I.new_zeros((2, *I.shape[:-2], h2 + 2 * ry, w2 + 2 * rx))
    inner = buf[..., ry : ry + h2, rx : rx + w2]
    _gather(coef, _selection(phases_of(M), ry), inner)
    if h2 > h:
        inner[..., h:, :] = 0
    if w2 > w:
        inner[..., w:] = 0
    sa, sb = box_sum_padded(buf, rx, ry)[..., :h, :w].unbind(0)
    return (sa * I + sb) / count(torch.ones_like(I[:1, :1]), rx, ry, True)


def _stacked_sums(pairs, rx: int, ry: int) -> list[torch.Tensor]:
    """Window sums of the products ``a * b`` of ``pairs`` (``b`` may be None), one batched call.

    The products are written into one zero-padded buffer (no separate padding pass) and summed
    together; returns one tensor per pair, shaped like the broadcast of ``a`` and ``b``.
    """
    shape = torch.broadcast_shapes(
        *[a.shape if b is None else torch.broadcast_shapes(a.shape, b.shape) for a, b in pairs]
    )
    h, w = shape[-2:]
    ref = pairs[0][0]
    buf = ref.new_zeros((len(pairs), *shape[:-2], h + 2 * ry, w + 2 * rx))
    for k, (a, b) in enumerate(pairs):
        dst = buf[k, ..., ry : ry + h, rx : rx + w]
        if b is None:
            dst.copy_(a)
        elif torch.is_grad_enabled() and (a.requires_grad or b.requires_grad):
            dst.copy_(a * b)  # out= is not differentiable
        else:
            torch.mul(a, b, out=dst)
    s = box_sum_padded(buf, rx, ry)
    return list(s.unbind(0))


def hfilter(x: torch.Tensor, half: list[float]) -> torch.Tensor:
    """Symmetric filter along rows (taps ``[c0, c1, ...]``, centre first), reflect padding."""
    r = len(half) - 1
    return sym_valid(F.pad(x, (r, r, 0, 0), mode="reflect"), half, -1)


def vfilter(x: torch.Tensor, half: list[float]) -> torch.Tensor:
    """Symmetric filter along columns, reflect padding."""
    r = len(half) - 1
    return sym_valid(F.pad(x, (0, 0, r, r), mode="reflect"), half, -2)


def transposed(fn, *tensors: torch.Tensor):
    """``fn`` applied to the transposed planes (rows <-> columns), results transposed back.

    The planes are copied transposed (contiguous): element-wise work on transposed views walks
    memory across the rows and is several times slower on the CPU.
    """
    out = fn(*[t.transpose(-1, -2).contiguous() for t in tensors])
    if isinstance(out, tuple):
        return tuple(o.transpose(-1, -2).contiguous() for o in out)
    return out.transpose(-1, -2).contiguous()


def guided_fit(
    I: torch.Tensor,
    p: torch.Tensor,
    M: torch.Tensor,
    rx: int,
    ry: int,
    *,
    kind: str = "ri",
    eps: float = 0.0,
    lap_I: torch.Tensor | None = None,
    lap_p: torch.Tensor | None = None,
    M_lap: torch.Tensor | None = None,
    floor: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-window coefficients ``(a, b, n)`` of the masked linear fit ``p ~ a I + b``.

    Args:
        I, p: ``(B, C, H, W)`` guide and input (``p`` is read only where ``M`` is set).
        M: ``(1 or B, C, H, W)`` 0/1 mask of the samples.
        rx, ry: window radii along x and y.
        kind: ``"ri"`` (intensity least squares) or ``"mlri"`` (Laplacian least squares, needs
            ``lap_I``, ``lap_p``; their statistics are taken where ``M_lap`` is set, default ``M``).
        eps: regularisation added to the denominator.
        floor: floor the denominator's variance at :data:`VAR_FLOOR` (Kiku's code).

    Returns:
        ``a``, ``b`` and ``n`` (the number of samples in each window, at least 1).
    """
    a, b, n, _ = _fit(I, p, M, rx, ry, kind, eps, lap_I, lap_p, M_lap, floor)
    return a, b, n


def _fit(I, p, M, rx, ry, kind, eps, lap_I, lap_p, M_lap, floor, separable=False):
    n = count(M, rx, ry, separable).clamp_min(1.0)  # masks are (1, C, H, W): computed once, broadcast
    pm, im = p * M, I * M
    s_ii = s_ip = None
    if kind == "mlri":
        ml = M if M_lap is None else M_lap
        nl = n if M_lap is None else count(ml, rx, ry, separable).clamp_min(1.0)
        lIm = lap_I * ml
        s_i, s_p, cross, var = _stacked_sums([(im, None), (pm, None), (lIm, lap_p), (lIm, lap_I)], rx, ry)
        cross, var = cross / nl, var / nl
    else:
        s_i, s_p, s_ip, s_ii = _stacked_sums([(im, None), (pm, None), (im, p), (im, I)], rx, ry)
    mean_I, mean_p = s_i / n, s_p / n
    if kind != "mlri":
        cross = s_ip / n - mean_I * mean_p
        var = s_ii / n - mean_I * mean_I
    if floor:
        var = var.clamp_min(VAR_FLOOR)
    a = cross / (var + eps)
    b = mean_p - a * mean_I
    return a, b, n, {"pm": pm, "im": im, "s_i": s_i, "s_p": s_p, "s_ii": s_ii, "s_ip": s_ip}


def masked_guided_filter(
    I: torch.Tensor,
    p: torch.Tensor,
    M: torch.Tensor,
    rx: int,
    ry: int,
    *,
    kind: str = "ri",
    eps: float = 0.0,
    lap_I: torch.Tensor | None = None,
    lap_p: torch.Tensor | None = None,
    M_lap: torch.Tensor | None = None,
    floor: bool = True,
    weighted: bool = False,
    separable: bool = False,
) -> torch.Tensor:
    """Masked guided filter: ``mean(a) I + mean(b)`` with the coefficients of :func:`guided_fit`.

    ``weighted=False`` averages the coefficients of the windows covering a pixel uniformly
    (Kiku et al.); ``weighted=True`` weights each window by the inverse RMS of its fit residual
    ``p - (a I + b)`` over its samples (Monno et al. 2015). ``separable``: every mask channel is
    the outer product of its row and column profiles (CFA lattices, whole rows): their window
    counts come from 1-D sums.

    Example:
        >>> I = torch.linspace(0, 1, 40).view(1, 1, 4, 10)
        >>> M = torch.ones_like(I)
        >>> q = masked_guided_filter(I, 2 * I + 0.1, M, 2, 1)  # an exact linear model is kept
        >>> bool(torch.allclose(q, 2 * I + 0.1, atol=1e-5))
        True
    """
    a, b, n, s = _fit(I, p, M, rx, ry, kind, eps, lap_I, lap_p, M_lap, floor, separable)
    if weighted:
        # RMS over each window's samples of its own fit residual p - (a I + b), from window sums
        s_ii = box_sum(s["im"] * I, rx, ry) if s["s_ii"] is None else s["s_ii"]
        s_ip = box_sum(s["pm"] * I, rx, ry) if s["s_ip"] is None else s["s_ip"]
        s_pp = box_sum(s["pm"] * p, rx, ry)
        e2 = (s_pp - 2 * a * s_ip - 2 * b * s["s_p"] + a * a * s_ii + 2 * a * b * s["s_i"]) / n
        e2 = e2 + b * b  # (b^2 N) / N; b = 0 in windows without samples
        w = e2.clamp_min(RMS_FLOOR * RMS_FLOOR).rsqrt()
        sw, saw, sbw = _stacked_sums([(w, None), (a, w), (b, w)], rx, ry)
        return (saw * I + sbw) / sw
    sa, sb = _stacked_sums([(a, None), (b, None)], rx, ry)
    return (sa * I + sb) / count(torch.ones_like(a[:1, :1]), rx, ry, True)
