"""Putative matches by normalised cross-correlation of windows (Gevrekci 2009, eq. 1.29).

``NCC(p, q) = sum (I1 - mean I1)(I2 - mean I2) / (||I1 - mean I1|| ||I2 - mean I2||)`` over a
window around each feature point; NCC is invariant to a gain and offset change of either
window. Matches are searched inside a search window around the (predicted) position,
kept when mutually best and above a threshold, then refined to sub-pixel accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from srtorch.core.checks import check_shape

__all__ = ["NCCMatches", "apply_homography", "extract_patches", "ncc_descriptors", "ncc_match"]


def apply_homography(H: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Map ``(K, 2)`` points ``(x, y)`` by a ``(3, 3)`` homography.

    Example:
        >>> apply_homography(torch.eye(3) * 2, torch.tensor([[1.0, 2.0]])).tolist()
        [[1.0, 2.0]]
    """
    ph = torch.cat([points, torch.ones_like(points[:, :1])], dim=1) @ H.to(points.dtype).T
    return ph[:, :2] / ph[:, 2:3]


def extract_patches(image: torch.Tensor, points: torch.Tensor, radius: int) -> torch.Tensor:
    """Bilinearly sampled square windows ``(K, (2r+1)^2)`` centred on sub-pixel points.

    Convention:
        ``image`` is ``(1, 1, H, W)``; points ``(x, y)`` at pixel centres (align_corners=True);
        samples outside the image are 0 (callers drop such windows).

    Example:
        >>> img = torch.arange(25.0).view(1, 1, 5, 5)
        >>> extract_patches(img, torch.tensor([[2.0, 2.0]]), 1).view(3, 3)[1].tolist()
        [11.0, 12.0, 13.0]
    """
    check_shape(image, "1 1 H W", name="image")
    h, w = image.shape[-2:]
    d = torch.arange(-radius, radius + 1, device=image.device, dtype=image.dtype)
    oy, ox = torch.meshgrid(d, d, indexing="ij")
    px = points[:, 0, None, None].to(image.dtype) + ox  # (K, S, S)
    py = points[:, 1, None, None].to(image.dtype) + oy
    grid = torch.stack([2 * px / max(w - 1, 1) - 1, 2 * py / max(h - 1, 1) - 1], dim=-1)
    k = points.shape[0]
    s = 2 * radius + 1
    out = F.grid_sample(
        image.expand(1, 1, h, w), grid.view(1, k * s, s, 2), mode="bilinear", align_corners=True
    )
    return out.view(k, s * s)


def ncc_descriptors(patches: torch.Tensor, eps: float = 1e-8) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero-mean, unit-norm windows (so NCC = dot product) and their standard deviations."""
    z = patches - patches.mean(dim=1, keepdim=True)
    n = z.norm(dim=1, keepdim=True)
    return z / n.clamp_min(eps), n.squeeze(1) / patches.shape[1] ** 0.5


@dataclass
class NCCMatches:
    """Matched point pairs: ``src[i]`` in the source frame <-> ``ref[i]`` in the reference.

    Attributes:
        src: ``(K, 2)`` points in the source frame (as detected).
        ref: ``(K, 2)`` matched points in the reference, refined to sub-pixel.
        score: ``(K,)`` NCC of each match.
    """

    src: torch.Tensor
    ref: torch.Tensor
    score: torch.Tensor

    def __len__(self) -> int:
        return int(self.src.shape[0])


def _inside(points: torch.Tensor, h: int, w: int, margin: float) -> torch.Tensor:
    x, y = points[:, 0], points[:, 1]
    return (x >= margin) & (x <= w - 1 - margin) & (y >= margin) & (y <= h - 1 - margin)


def ncc_match(
    ref: torch.Tensor,
    src: torch.Tensor,
    points_ref: torch.Tensor,
    points_src: torch.Tensor,
    *,
    H_ref_src: torch.Tensor | None = None,
    radius: int = 7,
    search: float = 32.0,
    threshold: float = 0.8,
    mutual: bool = True,
    subpixel: bool = True,
    min_std: float = 1e-3,
) -> NCCMatches:
    """Match feature points of ``src`` to those of ``ref`` by NCC inside a search window.

    Every source point is compared with every reference point whose position lies within
    ``search`` pixels (Chebyshev) of its predicted position ``H_ref_src p`` (identity when
    ``None``), all at once as one matrix product of zero-mean unit-norm windows. Matches are
    kept when mutually best (``mutual``) and ``NCC >= threshold``; then each reference
    position is refined to sub-pixel by a separable parabola fit of the NCC at the 3x3
    integer offsets around it (offset clamped to +-0.5 px).

    Convention:
        ``ref``, ``src``: ``(1, 1, H, W)`` grey frames (any exposure: NCC absorbs gain/offset);
        points ``(x, y)``.

    Args:
        ref: reference frame.
        src: source frame.
        points_ref: ``(Kr, 2)`` feature points of ``ref``.
        points_src: ``(Ks, 2)`` feature points of ``src``.
        H_ref_src: optional ``(3, 3)`` prediction of the motion.
        radius: window half-size (window ``2r+1`` square).
        search: search half-window in pixels around the predicted position.
        threshold: minimum NCC of a putative match.
        mutual: keep only mutual best matches.
        subpixel: refine the reference positions.
        min_std: windows with a smaller intensity standard deviation (flat) are ignored.

    Returns:
        :class:`NCCMatches`.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> img = torch.rand(1, 1, 40, 40, generator=g)
        >>> src = torch.roll(img, shifts=(0, 2), dims=(2, 3))  # src(x) = img(x - 2)
        >>> p = torch.tensor([[20.0, 20.0], [12.0, 25.0]])
        >>> m = ncc_match(img, 0.5 * src + 0.1, p, p + torch.tensor([2.0, 0.0]))
        >>> (m.src - m.ref).round(decimals=1).abs().tolist()
        [[2.0, 0.0], [2.0, 0.0]]
    """
    check_shape(ref, "1 1 H W", name="ref")
    check_shape(src, "1 1 H W", name="src")
    hr, wr = ref.shape[-2:]
    hs, ws = src.shape[-2:]
    dev, dt = ref.device, ref.dtype
    pr = points_ref.to(device=dev, dtype=dt)
    ps = points_src.to(device=dev, dtype=dt)
    pr = pr[_inside(pr, hr, wr, radius + 1)]
    ps = ps[_inside(ps, hs, ws, radius)]
    empty = NCCMatches(ps[:0], pr[:0], torch.zeros(0, device=dev, dtype=dt))
    if len(pr) == 0 or len(ps) == 0:
        return empty
    dr, sr = ncc_descriptors(extract_patches(ref, pr, radius))
    ds, ss = ncc_descriptors(extract_patches(src, ps, radius))
    pred = ps if H_ref_src is None else apply_homography(H_ref_src.to(device=dev, dtype=dt), ps)
    near = (pred[:, None, :] - pr[None, :, :]).abs().amax(dim=-1) <= search
    near &= (ss >= min_std)[:, None] & (sr >= min_std)[None, :]
    score = ds @ dr.T
    score = score.masked_fill(~near, -2.0)
    best_r = score.argmax(dim=1)  # for each src point, its best ref point
    best_s = score.argmax(dim=0)
    s_best = score.gather(1, best_r[:, None]).squeeze(1)
    keep = s_best >= threshold
    if mutual:
        keep &= best_s[best_r] == torch.arange(len(ps), device=dev)
    idx_s = torch.nonzero(keep).squeeze(1)
    if len(idx_s) == 0:
        return empty
    m_src, m_ref, m_sc = ps[idx_s], pr[best_r[idx_s]], s_best[idx_s]
    if subpixel:
        m_ref = _refine_subpixel(ref, m_ref, ds[idx_s], radius)
    return NCCMatches(m_src, m_ref, m_sc)


def _refine_subpixel(
    ref: torch.Tensor, pts: torch.Tensor, desc_src: torch.Tensor, radius: int
) -> torch.Tensor:
    """Parabola fit of NCC over the 3x3 integer offsets around each matched reference point."""
    k = len(pts)
    d = torch.tensor([-1.0, 0.0, 1.0], device=pts.device, dtype=pts.dtype)
    oy, ox = torch.meshgrid(d, d, indexing="ij")
    off = torch.stack([ox.flatten(), oy.flatten()], dim=1)  # (9, 2)
    cand = (pts[:, None, :] + off[None]).reshape(-1, 2)
    dc, _ = ncc_descriptors(extract_patches(ref, cand, radius))
    s = (dc.view(k, 9, -1) * desc_src[:, None, :]).sum(-1).view(k, 3, 3)  # [row(y), col(x)]

    def vertex(sm, s0, sp):
        den = sm - 2 * s0 + sp
        v = 0.5 * (sm - sp) / torch.where(den.abs() > 1e-12, den, torch.full_like(den, -1e-12))
        ok = den < 0  # a maximum
        return torch.where(ok, v.clamp(-0.5, 0.5), torch.zeros_like(v))

    dx = vertex(s[:, 1, 0], s[:, 1, 1], s[:, 1, 2])
    dy = vertex(s[:, 0, 1], s[:, 1, 1], s[:, 2, 1])
    return pts + torch.stack([dx, dy], dim=1)
