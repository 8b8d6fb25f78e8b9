"""Synthetic exposure-diverse bursts with ground truth, for the photometric SR pipelines.

A high-resolution radiance map ``q`` is seen by ``N`` frames through the imaging
model of the dissertation (eq. 3.12): ``z_i = Q(f(t_i D C W_i q) + n)``, with a
camera response ``f`` (:class:`~srtorch.photometric.response.CameraResponse`,
saturating at 1), exposure times ``t_i``, sub-pixel homographies ``W_i``, a
Gaussian PSF ``C``, decimation ``D`` and 8-bit quantisation ``Q``. Optionally an
object moves between frames (a patch pasted at a different place in each
frame's scene), to test robustness to model violations.

Convention:
    ``H_ref_src`` ``(N, 3, 3)`` in LR pixels, frame -> reference (frame 0 or
    ``reference``); LR pixel ``i`` centred at HR ``F i + (F - 1) / 2`` (the standard grid). The
    ground truth of the intensity domain is ``f(t_ref q)`` on the HR grid (the reference's tonal
    range).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from srtorch.core.checks import check_finite, check_shape

__all__ = [
    "SyntheticPhotometricBurst",
    "knee_response",
    "textured_scene",
    "random_homographies",
    "synthetic_photometric_burst",
]


@dataclass
class SyntheticPhotometricBurst:
    """A synthetic burst and its ground truth.

    Attributes:
        frames: ``(N, C, h, w)`` encoded intensities on [0, 1].
        H_ref_src: ``(N, 3, 3)`` true homographies in LR pixels.
        exposure_times: ``(N,)``.
        radiance: ``(C, H, W)`` HR radiance of the reference scene.
        truth: ``(C, H, W)`` HR ground truth in the reference's tonal range, ``f(t_ref q)``.
        crf: the camera response used.
        reference: index of the reference frame.
        moving_mask: ``(1, H, W)`` HR mask (reference grid) of every place the
            moving object covers in any frame (all False without one).
    """

    frames: torch.Tensor
    H_ref_src: torch.Tensor
    exposure_times: torch.Tensor
    radiance: torch.Tensor
    truth: torch.Tensor
    crf: object
    reference: int
    moving_mask: torch.Tensor


def knee_response(channels: int = 3, knee: float = 0.3, gamma: float = 1.6, levels: int = 256, **kw):
    """A film-like camera response with a shoulder: ``f(E) = ((1 + k) E / (E + k))^(1 / gamma)``.

    Not a power law, so the intensity mapping between two exposures is not affine
    (a gamma camera's is: ``z_j = r^(1/gamma) z_i``). ``E`` on [0, 1] (``f(1) = 1``).

    Example:
        >>> crf = knee_response(1)
        >>> round(float(crf(torch.full((1, 1, 1), 1.0))), 3), round(float(crf(torch.full((1, 1, 1), 0.1))), 3)
        (1.0, 0.495)
    """
    from srtorch.photometric.response import CameraResponse

    E = torch.linspace(0, 1, 4096, **kw)
    z = ((1 + knee) * E / (E + knee)).pow(1.0 / gamma)
    return CameraResponse.from_response(E, z.expand(channels, -1).contiguous(), levels=levels, method="knee")


def textured_scene(
    generator: torch.Generator | None = None, channels: int = 3, size: int = 64
) -> torch.Tensor:
    """A small test scene ``(C, size, size)`` on [0, 1]: smooth colour blobs plus mid-frequency texture.

    Example:
        >>> textured_scene(torch.Generator().manual_seed(0), 3, 32).shape
        torch.Size([3, 32, 32])
    """
    import torch.nn.functional as Fn

    x = torch.rand(1, channels, size // 4, size // 4, generator=generator)
    x = Fn.interpolate(x, size=(size, size), mode="bicubic", align_corners=True)
    fine = torch.rand(1, channels, size // 2, size // 2, generator=generator)
    x = x + 0.3 * Fn.interpolate(fine, size=(size, size), mode="bilinear", align_corners=True)
    return x[0].clamp(0, 1)


def random_homographies(
    n: int,
    *,
    max_shift: float = 2.0,
    max_rotation_deg: float = 1.0,
    center: tuple[float, float] = (0.0, 0.0),
    reference: int = 0,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Random sub-pixel similarity homographies ``(n, 3, 3)`` (rotation about ``center`` + shift).

    The reference's is the identity.

    Example:
        >>> H = random_homographies(4, generator=torch.Generator().manual_seed(0))
        >>> H.shape, bool((H[0] == torch.eye(3, dtype=H.dtype)).all())
        (torch.Size([4, 3, 3]), True)
    """
    u = torch.rand(n, 3, generator=generator, dtype=torch.float64) * 2 - 1
    th = u[:, 0] * math.radians(max_rotation_deg)
    tx, ty = u[:, 1] * max_shift, u[:, 2] * max_shift
    cx, cy = center
    c, s = torch.cos(th), torch.sin(th)
    H = torch.zeros(n, 3, 3, dtype=torch.float64)
    H[:, 0, 0], H[:, 0, 1], H[:, 1, 0], H[:, 1, 1] = c, -s, s, c
    H[:, 0, 2] = cx - c * cx + s * cy + tx
    H[:, 1, 2] = cy - s * cx - c * cy + ty
    H[:, 2, 2] = 1.0
    H[reference] = torch.eye(3, dtype=torch.float64)
    return H.to(dtype)


def synthetic_photometric_burst(
    radiance: torch.Tensor,
    scale: int,
    exposure_times: Sequence[float] | torch.Tensor,
    crf=None,
    *,
    H_ref_src: torch.Tensor | None = None,
    reference: int = 0,
    psf_sigma: float = 1.0,
    noise_std: float = 0.0,
    levels: int | None = 256,
    max_shift: float = 2.0,
    max_rotation_deg: float = 1.0,
    moving_object: dict | None = None,
    generator: torch.Generator | None = None,
) -> SyntheticPhotometricBurst:
    """Photograph an HR radiance map ``(C, H, W)`` as an exposure-diverse LR burst.

    Args:
        radiance: ``(C, H, W)`` non-negative HR radiance; ``H, W`` multiples of ``scale``.
        scale: integer factor ``F``.
        exposure_times: ``(N,)`` exposure times ``t_i`` (``z = f(t q)``).
        crf: camera response (default: gamma 2.2 with ``C`` channels).
        H_ref_src: ``(N, 3, 3)`` LR homographies (default: :func:`random_homographies`).
        reference: the reference frame (identity homography).
        psf_sigma: Gaussian PSF sigma in LR pixels (``<= 0``: none).
        noise_std: Gaussian noise std on the encoded values (before quantisation).
        levels: quantisation levels (``None``: keep floats).
        max_shift, max_rotation_deg: ranges of the random homographies.
        moving_object: ``{"size": s, "value": v, "path": [(x0, y0), (x1, y1)]}`` in HR
            pixels: a square of side ``s`` and radiance ``v`` (float or ``(C,)``)
            moving linearly from the first to the last point over the frames
            (the reference sees it at its own point of the path).
        generator: randomness (homographies, noise).

    Returns:
        :class:`SyntheticPhotometricBurst`.

    Example:
        >>> q = torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(0))
        >>> sb = synthetic_photometric_burst(q, 2, [1.0, 0.5, 2.0])
        >>> sb.frames.shape, sb.truth.shape
        (torch.Size([3, 3, 16, 16]), torch.Size([3, 32, 32]))
    """
    from srtorch.operators import burst_operator, gaussian_psf
    from srtorch.photometric.response import CameraResponse

    s = check_shape(radiance, "C H W", name="radiance")
    check_finite(radiance, "radiance")
    C, Hh, Wh = s["C"], s["H"], s["W"]
    if Hh % scale or Wh % scale:
        raise ValueError(f"radiance size {(Hh, Wh)} must be a multiple of scale {scale}")
    dt, dev = radiance.dtype, radiance.device
    t = torch.as_tensor(exposure_times, dtype=dt).flatten().to(dev)
    n = t.numel()
    if crf is None:
        crf = CameraResponse.gamma(2.2, channels=C, dtype=dt).to(dev)
    h, w = Hh // scale, Wh // scale
    if H_ref_src is None:
        H_ref_src = random_homographies(
            n,
            max_shift=max_shift,
            max_rotation_deg=max_rotation_deg,
            center=((w - 1) / 2, (h - 1) / 2),
            reference=reference,
            generator=generator,
        )
    H = H_ref_src.to(dtype=torch.float64)
    psf = gaussian_psf(psf_sigma * scale, dtype=dt, device=dev) if psf_sigma > 0 else None
    op = burst_operator(H.to(dt).to(dev), scale, psf, (Hh, Wh))
    moving = torch.zeros(1, Hh, Wh, dtype=torch.bool, device=dev)
    if moving_object is None:
        E = op.A(radiance[None])[0]  # (N, C, h, w)
        q_ref = radiance
    else:
        size = int(moving_object.get("size", Hh // 6))
        val = torch.as_tensor(moving_object.get("value", 0.0), dtype=dt, device=dev).reshape(-1, 1, 1)
        (x0, y0), (x1, y1) = moving_object["path"]
        scenes = []
        for i in range(n):
            a = i / max(n - 1, 1)
            px, py = round(x0 + a * (x1 - x0)), round(y0 + a * (y1 - y0))
            qi = radiance.clone()
            qi[:, py : py + size, px : px + size] = val.expand(C, -1, -1)
            moving[:, py : py + size, px : px + size] = True
            scenes.append(qi)
        E = torch.stack([op.A(scenes[i][None])[0, i] for i in range(n)])
        q_ref = scenes[reference]
    z = crf(E * t.view(n, 1, 1, 1))
    if noise_std > 0:
        z = z + noise_std * torch.randn(z.shape, generator=generator, dtype=dt).to(dev)
    z = z.clamp(0, 1)
    if levels is not None:
        z = torch.round(z * (levels - 1)) / (levels - 1)
    truth = crf(q_ref * t[reference]).clamp(0, 1)
    return SyntheticPhotometricBurst(z, H, t, q_ref, truth, crf, reference, moving)
