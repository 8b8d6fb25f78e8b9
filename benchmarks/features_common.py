"""Helpers shared by the features/registration benchmarks: EMoR camera response, Kodak loading.

(Not a benchmark itself: ``python -m benchmarks.features_common`` does nothing.)
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch


def load_rgb(path: Path) -> torch.Tensor:
    """``(3, H, W)`` float on [0, 1] via srtorch.io.read_image when present, else OpenCV."""
    try:
        from srtorch.io import read_image

        return read_image(path)[:3]
    except ImportError:  # pragma: no cover - io is written by another helper
        import cv2

        a = cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255.0
        return torch.from_numpy(a.copy()).permute(2, 0, 1)


def luma(rgb: torch.Tensor) -> torch.Tensor:
    w = torch.tensor([0.299, 0.587, 0.114], dtype=rgb.dtype).view(-1, 1, 1)
    return (rgb[..., :3, :, :] * w).sum(-3, keepdim=True)


class EmorResponse:
    """Mean EMoR camera response f0 (Grossberg & Nayar 2004): ``z = f(E)``, ``E = f^-1(z)`` on [0, 1]."""

    def __init__(self, root: Path) -> None:
        text = (root / "crf_emor" / "emor.txt").read_text()
        blocks = re.split(r"\n?\s*([A-Za-z0-9()]+)\s*=\s*\n", "\n" + text)
        vals = {
            blocks[i]: np.array(blocks[i + 1].split(), dtype=np.float64) for i in range(1, len(blocks) - 1, 2)
        }
        self.E = torch.tensor(vals["E"])
        self.f = torch.tensor(vals["f0"])

    def forward(self, E: torch.Tensor) -> torch.Tensor:
        x = E.clamp(0, 1).to(torch.float64).flatten()
        idx = torch.searchsorted(self.E, x).clamp(1, len(self.E) - 1)
        x0, x1 = self.E[idx - 1], self.E[idx]
        y0, y1 = self.f[idx - 1], self.f[idx]
        t = (x - x0) / (x1 - x0)
        return (y0 + t * (y1 - y0)).view(E.shape).to(E.dtype)

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        x = z.clamp(0, 1).to(torch.float64).flatten()
        idx = torch.searchsorted(self.f, x).clamp(1, len(self.f) - 1)
        x0, x1 = self.f[idx - 1], self.f[idx]
        y0, y1 = self.E[idx - 1], self.E[idx]
        t = (x - x0) / (x1 - x0).clamp_min(1e-12)
        return (y0 + t * (y1 - y0)).view(z.shape).to(z.dtype)

    def expose(self, z: torch.Tensor, ratio: float, quantize: bool = True) -> torch.Tensor:
        """Re-expose a display-encoded image by ``ratio`` (linearise, scale, re-encode, clip, 8-bit)."""
        out = self.forward((self.inverse(z) * ratio).clamp(0, 1))
        return (out * 255).round() / 255 if quantize else out


def nonuniform_exposures(
    crf: EmorResponse, z: torch.Tensor, generator: torch.Generator
) -> list[torch.Tensor]:
    """Six re-exposures of ``z`` under smooth *non-uniform* gain fields (ramp + blob), through the CRF.

    Peak gains x2, x2, x4, x4, x8, x8 (each field spans gain^-1 ... gain over the image): linearise
    with the EMoR response, multiply by the field, re-encode, clip, 8-bit - the dissertation's
    condition ("non-uniform illumination changes and severe saturation") on a photo whose
    geometry is fixed (true homography = identity). The fields come from ``generator`` (seed it;
    the repeatability benchmark uses one generator seeded 1234 over its photos in order).
    """
    import math

    g0 = generator
    h, w = z.shape[-2:]
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
    out = []
    for amp in (math.log(2), math.log(4), math.log(8)):
        for _ in range(2):
            th = float(torch.rand(1, generator=g0)) * 2 * math.pi
            cx, cy = (torch.rand(2, generator=g0) * 2 - 1).tolist()
            ramp = xx * math.cos(th) + yy * math.sin(th)
            blob = torch.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 0.3)
            field = 0.6 * ramp + 0.8 * blob - 0.3
            field = field / field.abs().max()
            gain = torch.exp(amp * field)
            e = crf.inverse(z) * gain.to(z.dtype)
            out.append((crf.forward(e.clamp(0, 1)) * 255).round() / 255)
    return out
