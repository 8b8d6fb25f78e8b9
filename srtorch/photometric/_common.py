"""Input checks and pixel sampling shared by the CRF estimators and the merge (private)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from srtorch.core.checks import BurstError, ShapeError, check_finite, check_tensor

__all__ = ["level_pair_sum", "prepare_burst", "prepare_valid", "sample_pixels"]


def prepare_burst(
    burst: torch.Tensor,
    exposure_times: torch.Tensor | Sequence[float] | None,
    name: str = "burst",
    min_frames: int = 2,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Return ``(burst (B, N, C, H, W), times (B, N) or None)``; accepts ``(N, C, H, W)`` too."""
    check_tensor(burst, name)
    if burst.dim() == 4:
        burst = burst[None]
    if burst.dim() != 5:
        raise ShapeError(f"{name} must have shape (B, N, C, H, W) or (N, C, H, W), got {tuple(burst.shape)}")
    if not burst.is_floating_point():
        raise TypeError(f"{name} must be a floating tensor on [0, 1], got {burst.dtype}")
    B, N = burst.shape[:2]
    if N < min_frames:
        raise BurstError(
            f"{name} has {N} frame(s); at least {min_frames} differently exposed frames are needed"
        )
    check_finite(burst, name)
    if exposure_times is None:
        return burst, None
    t = torch.as_tensor(exposure_times, dtype=torch.float64).to(burst.device)
    if t.dim() == 1:
        t = t.expand(B, -1)
    if t.shape != (B, N):
        raise ShapeError(f"exposure_times must have shape ({N},) or ({B}, {N}), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()) or bool((t <= 0).any()):
        raise ValueError(f"exposure_times must be finite and > 0, got {t.flatten().tolist()}")
    return burst, t.to(burst.dtype)


def prepare_valid(valid: torch.Tensor | None, burst: torch.Tensor) -> torch.Tensor | None:
    """Broadcast an optional boolean mask to ``burst``'s shape ``(B, N, C, H, W)``."""
    if valid is None:
        return None
    check_tensor(valid, "valid")
    v = valid if valid.dim() == 5 else valid[None]
    try:
        return v.to(torch.bool).expand_as(burst)
    except RuntimeError as e:
        raise ShapeError(
            f"valid mask {tuple(valid.shape)} does not broadcast to the burst {tuple(burst.shape)}"
        ) from e


def level_pair_sum(lev: torch.Tensor, values: torch.Tensor, levels: int) -> torch.Tensor:
    """``(K, K)`` sums of ``values[p, j, k]`` into the cell ``(lev[p, j], lev[p, k])``.

    The pair accumulation of the Debevec normal equations and of the noise model's
    deconvolution: ``lev`` ``(P, N)`` integer levels in ``[0, K)``, ``values`` ``(P, N, N)``.

    Example:
        >>> lev = torch.tensor([[0, 1]])
        >>> level_pair_sum(lev, torch.ones(1, 2, 2), 2).tolist()
        [[1.0, 1.0], [1.0, 1.0]]
    """
    idx = lev[:, :, None] * levels + lev[:, None, :]
    out = torch.bincount(idx.reshape(-1), values.reshape(-1), minlength=levels * levels)
    return out.view(levels, levels)


def _gradient_score(frames: torch.Tensor) -> torch.Tensor:
    """Local contrast ``(H W,)`` of a ``(N, C, H, W)`` stack: max over frames and channels of the
    3 x 3 range (max - min), an edge / texture detector robust to which frame is well exposed."""
    x = frames.amax(1, keepdim=True) if frames.shape[1] > 1 else frames
    mx = torch.nn.functional.max_pool2d(x, 3, 1, 1)
    mn = -torch.nn.functional.max_pool2d(-x, 3, 1, 1)
    return (mx - mn).amax((0, 1)).reshape(-1)


def sample_pixels(
    burst: torch.Tensor,
    valid: torch.Tensor | None,
    samples: int,
    generator: torch.Generator | None = None,
    stratify: bool = True,
    levels: int = 256,
    *,
    stratify_by: str = "reference",
    smooth_fraction: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pick pixel locations of each burst for CRF estimation.

    With ``stratify`` the locations are spread over ``levels`` strata (at most
    ``ceil(samples / levels)`` per stratum, chosen at random, then filled at random):
    ``stratify_by="reference"``: the intensity levels of the frame of median exposure
    (mean over channels); ``"stack"``: the mean over all frames and channels, which is
    monotone in the radiance and roughly uniform in its logarithm for a bracket of
    constant ratio, so the strata cover the scene's whole range (pixels saturated in the
    median frame included). Without ``stratify``: uniformly at random. Locations
    invalid in every frame are never picked.

    ``smooth_fraction < 1`` first keeps only that fraction of the locations with the
    lowest local contrast (3 x 3 range, max over frames): samples in flat regions are
    insensitive to residual misregistration (Debevec & Malik's advice).

    Returns:
        ``z (P, N, C)``, ``ok (P, N, C)`` (boolean validity), ``b (P,)`` burst index.
    """
    if stratify_by not in ("reference", "stack"):
        raise ValueError(f"stratify_by must be 'reference' or 'stack', got {stratify_by!r}")
    if not 0.0 < smooth_fraction <= 1.0:
        raise ValueError(f"smooth_fraction must be in (0, 1], got {smooth_fraction}")
    B, N, C, H, W = burst.shape
    flat = burst.reshape(B, N, C, H * W)
    vflat = None if valid is None else valid.reshape(B, N, C, H * W)
    zs, oks, bs = [], [], []
    per_level = max(1, -(-samples // levels))
    for b in range(B):  # loop over bursts, vectorised over pixels
        perm = torch.randperm(H * W, generator=generator).to(burst.device)
        if vflat is not None:
            anyok = vflat[b].any(0).any(0)[perm]
            perm = perm[anyok]
        if smooth_fraction < 1.0 and perm.numel() > samples:
            score = _gradient_score(burst[b])[perm]
            n_keep = max(samples, int(round(smooth_fraction * perm.numel())))
            perm = perm[torch.sort(torch.argsort(score, stable=True)[:n_keep]).values]
        if stratify:
            if stratify_by == "reference":
                ref = flat[b, N // 2, :, perm].mean(0)
            else:
                ref = flat[b][:, :, perm].mean((0, 1))
                lo, hi = ref.min(), ref.max()
                ref = (ref - lo) / (hi - lo).clamp_min(1e-12)
            lev = torch.round(ref.clamp(0, 1) * (levels - 1)).long()
            order = torch.sort(lev, stable=True).indices
            sl = lev[order]
            first = torch.searchsorted(sl, sl, right=False)
            rank = torch.arange(sl.numel(), device=sl.device) - first
            if stratify_by == "stack":  # round-robin over the strata: even where some are small
                take = torch.argsort(rank * levels + sl, stable=True)[:samples]
                pick = perm[order[take]]
            else:
                pick = perm[order[rank < per_level]]
            if stratify_by == "reference" and pick.numel() < samples:  # fill with others
                rest = perm[order[rank >= per_level]][: samples - pick.numel()]
                pick = torch.cat([pick, rest])
        else:
            pick = perm[:samples]
        z = flat[b][:, :, pick].permute(2, 0, 1)  # (P, N, C)
        zs.append(z)
        oks.append(
            torch.ones_like(z, dtype=torch.bool) if vflat is None else vflat[b][:, :, pick].permute(2, 0, 1)
        )
        bs.append(torch.full((pick.numel(),), b, device=burst.device, dtype=torch.long))
    return torch.cat(zs), torch.cat(oks), torch.cat(bs)
