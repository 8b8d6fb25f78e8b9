"""Synthetic brackets with known radiance, exposure times and camera (test helper)."""

from __future__ import annotations

import torch

from srtorch.photometric import CameraResponse, simulate_exposures

TIMES = [1 / 64, 1 / 16, 1 / 4, 1.0, 4.0]


def radiance_map(
    generator: torch.Generator, size=(48, 40), channels: int = 3, span: float = 9.0
) -> torch.Tensor:
    """``(1, C, H, W)`` log-uniform radiance over ``exp(span)`` with a smooth ramp (any order of pixels)."""
    h, w = size
    u = torch.rand(1, 1, h, w, generator=generator)
    ramp = torch.linspace(0, 1, w).view(1, 1, 1, w).expand(1, 1, h, w)
    x = 0.7 * u + 0.3 * ramp
    offs = torch.tensor([0.0, 0.2, -0.2][:channels]).view(1, channels, 1, 1)
    return torch.exp((x * span - span / 2 - 1.0) + offs)


def bracket(generator, crf: CameraResponse, times=TIMES, noise: float = 0.0, size=(48, 40), levels=256):
    q = radiance_map(generator, size, crf.channels)
    z = simulate_exposures(q, times, crf, noise_std=noise, levels=levels, generator=generator)
    return q, z
