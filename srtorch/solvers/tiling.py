"""Tiled super-resolution of large frames: overlapping tiles, seamless blending.

The reference LR grid is cut into core tiles of ``tile × tile`` LR pixels; each
is grown by a halo of ``halo`` LR pixels (clipped to the image). For each grown
tile the matching part of every frame is cropped (the bounding box of the tile
mapped through ``H_src_ref``, one common size for all frames), the homographies
are re-based onto the crops (``H' = T(−o_ref) H T(o_src)``), and the tile is
super-resolved with :func:`~srtorch.solvers.super_resolve`; frame pixels that see
beyond the tile get weight 0 (:func:`~srtorch.solvers.coverage_mask`). The HR
tiles are blended with a weight that is 1 on the core, falls linearly to 0 over
the inner half of the halo, and is 0 on the outer half (where the solution lacks
data from outside the tile); the weights are normalised, so the blend is
seamless and a constant scene stays constant.

Memory: the burst, the output and one tile's working set (``O(N · tile²)``),
i.e. linear in frames × pixels; time is linear in the number of tiles.

Convention:
    As :func:`~srtorch.solvers.super_resolve`; homographies in LR pixels.
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["blend_ramp", "run_tiled", "tile_grid"]


def tile_grid(n: int, tile: int, halo: int) -> list[tuple[int, int, int, int]]:
    """1-D tiling of ``range(n)``: ``(core_start, core_stop, start, stop)`` per tile.

    Example:
        >>> tile_grid(10, 4, 2)
        [(0, 4, 0, 6), (4, 8, 2, 10), (8, 10, 6, 10)]
    """
    if tile < 1 or halo < 0:
        raise ValueError(f"tile must be >= 1 and halo >= 0, got {tile}, {halo}")
    out = []
    for c0 in range(0, n, tile):
        c1 = min(c0 + tile, n)
        out.append((c0, c1, max(c0 - halo, 0), min(c1 + halo, n)))
    return out


def blend_ramp(start: int, stop: int, core0: int, core1: int, fade: float, dtype, device) -> torch.Tensor:
    """1-D blending weight on ``range(start, stop)``: 1 on ``[core0, core1)``, linear to 0 over ``fade``.

    Example:
        >>> blend_ramp(0, 8, 2, 6, 2.0, torch.float32, "cpu")
        tensor([0.0000, 0.5000, 1.0000, 1.0000, 1.0000, 1.0000, 0.5000, 0.0000])
    """
    i = torch.arange(start, stop, dtype=dtype, device=device)
    d = torch.clamp(core0 - i, min=0) + torch.clamp(i - (core1 - 1), min=0)
    if fade <= 0:
        return (d == 0).to(dtype)
    return torch.clamp(1.0 - d / fade, min=0.0)


def _src_box(H_src_ref: torch.Tensor, box: tuple[int, int, int, int], pad: int) -> torch.Tensor:
    """Per-frame bounding box ``(x0, y0, x1, y1)`` of the ref-LR box ``(y0, y1, x0, x1)`` mapped into it."""
    y0, y1, x0, x1 = box
    c = torch.tensor(
        [[x0, y0, 1.0], [x1 - 1, y0, 1.0], [x0, y1 - 1, 1.0], [x1 - 1, y1 - 1, 1.0]],
        dtype=H_src_ref.dtype,
        device=H_src_ref.device,
    )
    q = torch.einsum("nij,pj->npi", H_src_ref, c)
    pts = q[..., :2] / q[..., 2:3]
    lo = pts.min(1).values.floor() - pad
    hi = pts.max(1).values.ceil() + pad + 1
    return torch.cat([lo, hi], 1)  # (N, 4): x0, y0, x1, y1 (stop exclusive)


def run_tiled(
    solve: Any,
    burst: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    tile: int = 256,
    halo: int = 16,
    weights: torch.Tensor | None = None,
    x0: torch.Tensor | None = None,
    tile_callback: Any = None,
    reference: int = 0,
    **kwargs: Any,
):
    """Run ``solve`` (:func:`~srtorch.solvers.super_resolve`'s signature) tile by tile and blend.

    The engine of :func:`srtorch.solvers.super_resolve_tiled` (which passes
    ``super_resolve``; taking it as an argument keeps this module below the front door).

    Returns:
        :class:`~srtorch.solvers._loop.SRResult` whose ``x`` is the blended image,
        ``history`` the concatenated per-tile histories (``info["tile_iterations"]``
        lists the iterations of each tile), ``info["tiles"]`` the tile count.
    """
    from srtorch.core.memory import release_freed_memory
    from srtorch.solvers._loop import SRResult

    B, N, C, h, w = burst.shape
    F = int(scale)
    Hs = H_ref_src if H_ref_src.dim() == 4 else H_ref_src[None]
    Hs = Hs.expand(B, N, 3, 3)
    dt, dev = burst.dtype, burst.device
    out = torch.zeros(B, C, F * h, F * w, dtype=dt, device=dev)
    acc = torch.zeros(1, 1, F * h, F * w, dtype=dt, device=dev)
    ty, tx = tile_grid(h, tile, halo), tile_grid(w, tile, halo)
    total = len(ty) * len(tx) * B
    history: dict[str, list[float]] = {"cost": [], "step": [], "rel_change": []}
    tile_iters: list[int] = []
    converged = True
    done = 0
    fade = F * halo / 2.0
    ldt = torch.float64
    for b in range(B):
        H64 = Hs[b].detach().to(device="cpu", dtype=ldt)
        Hinv = torch.linalg.inv(H64)
        for cy0, cy1, y0, y1 in ty:
            for cx0, cx1, x0_, x1 in tx:
                th, tw = y1 - y0, x1 - x0_
                # every frame is cropped to the tile's size, centred on the tile mapped into it
                boxes = _src_box(Hinv, (y0, y1, x0_, x1), pad=2)
                cx = ((boxes[:, 0] + boxes[:, 2] - 1) / 2 - (tw - 1) / 2).round().clamp(0, w - tw).long()
                cy = ((boxes[:, 1] + boxes[:, 3] - 1) / 2 - (th - 1) / 2).round().clamp(0, h - th).long()
                cx[reference], cy[reference] = x0_, y0
                idx_y = (cy[:, None] + torch.arange(th)[None]).to(dev)  # (N, th)
                idx_x = (cx[:, None] + torch.arange(tw)[None]).to(dev)
                ar = torch.arange(N, device=dev)[:, None, None]
                yt = burst[b][ar, :, idx_y[:, :, None], idx_x[:, None, :]].permute(0, 3, 1, 2)[None]
                wt = None
                if weights is not None:
                    wb = torch.broadcast_to(weights, (B, N, weights.shape[2], h, w))[b]
                    wt = wb[ar, :, idx_y[:, :, None], idx_x[:, None, :]].permute(0, 3, 1, 2)[None]
                T_ref = torch.eye(3, dtype=ldt)
                T_ref[0, 2], T_ref[1, 2] = -x0_, -y0
                T_src = torch.eye(3, dtype=ldt).repeat(N, 1, 1)
                T_src[:, 0, 2], T_src[:, 1, 2] = cx.to(ldt), cy.to(ldt)
                Ht = (T_ref @ H64 @ T_src).to(device=dev, dtype=Hs.dtype)
                x0t = None if x0 is None else x0[b : b + 1, :, F * y0 : F * y1, F * x0_ : F * x1]
                res = solve(yt, Ht[None], F, weights=wt, x0=x0t, tile=0, reference=reference, **kwargs)
                tile_iters.append(res.iterations)
                converged = converged and res.converged
                for k_, v in res.history.items():
                    history.setdefault(k_, []).extend(v)
                wy = blend_ramp(F * y0, F * y1, F * cy0, F * cy1, fade, dt, dev)
                wx = blend_ramp(F * x0_, F * x1, F * cx0, F * cx1, fade, dt, dev)
                wgt = wy[:, None] * wx[None, :]
                sl = (slice(F * y0, F * y1), slice(F * x0_, F * x1))
                out[b : b + 1, :, sl[0], sl[1]] += res.x[..., : F * th, : F * tw] * wgt
                if b == 0:
                    acc[..., sl[0], sl[1]] += wgt
                done += 1
                release_freed_memory()  # the heap's fragmentation stays one tile's (srtorch.core.memory)
                if tile_callback is not None:
                    tile_callback(done, total)
    x = out / acc.clamp_min(torch.finfo(dt).tiny)
    return SRResult(
        x=x,
        iterations=max(tile_iters) if tile_iters else 0,
        converged=converged,
        stop_reason="tiles",
        history=history,
        method=str(kwargs.get("method", "")),
        info={"tiles": len(ty) * len(tx), "tile_iterations": tile_iters, "tile": tile, "halo": halo},
    )
