"""OSR in the solver front door: ``super_resolve(..., cfa=...)`` with the operator ``M D C W_i``."""

from __future__ import annotations

import pytest
import torch

from srtorch.core.checks import ShapeError
from srtorch.demosaic import demosaic
from srtorch.operators import upsample_to_hr
from srtorch.operators.registry import random_test_homographies
from srtorch.solvers import make_operator, super_resolve
from srtorch.synth import synthesize_burst
from srtorch.testing import check_adjoint, check_linearity


def _psnr(x: torch.Tensor, ref: torch.Tensor, border: int = 6) -> float:
    d = (x.clamp(0, 1) - ref)[..., border:-border, border:-border].double()
    return float(-10 * torch.log10((d**2).mean()))


def _smooth_scene(g: torch.Generator, size: int = 64) -> torch.Tensor:
    x = torch.rand(1, 3, size // 4, size // 4, generator=g)
    return torch.nn.functional.interpolate(x, size=(size, size), mode="bicubic", align_corners=True)[0].clamp(
        0, 1
    )


@pytest.mark.parametrize("cfa", ["RGGB", "GBRG"])
@pytest.mark.parametrize("scale", [1, 2, 3])
def test_osr_operator_is_exactly_adjoint(cfa, scale):
    g = torch.Generator().manual_seed(scale)
    lr = (7, 9)
    hr = (lr[0] * scale, lr[1] * scale)
    H = random_test_homographies(3, lr, batch=2, generator=g)
    op = make_operator(H, scale, 0.8, hr, dtype=torch.float64, device=torch.device("cpu"), cfa=cfa)
    x_shape = (2, 3, *hr)
    assert op.A(torch.rand(x_shape, dtype=torch.float64, generator=g)).shape == (2, 3, 1, *lr)
    check_adjoint(op, x_shape, generator=g)
    check_linearity(op, x_shape, generator=g)


def test_osr_shapes_and_constant_scene():
    z = torch.full((2, 4, 1, 10, 12), 0.3)
    H = torch.eye(3).repeat(4, 1, 1)
    H[1:, 0, 2] = torch.tensor([0.5, 0.0, 0.5])
    H[1:, 1, 2] = torch.tensor([0.0, 0.5, 0.5])
    res = super_resolve(z, H, 2, cfa="RGGB", method="ibp", max_iter=5)
    assert res.x.shape == (2, 3, 20, 24)
    assert res.info["cfa"] == "RGGB"
    assert torch.allclose(res.x, torch.full_like(res.x, 0.3), atol=1e-4)


def test_osr_bad_input():
    H = torch.eye(3).repeat(2, 1, 1)
    with pytest.raises(ShapeError, match="mosaics"):
        super_resolve(torch.rand(1, 2, 3, 10, 10), H, 2, cfa="RGGB")
    with pytest.raises(ValueError, match="pattern|CFA|cfa"):
        super_resolve(torch.rand(1, 2, 1, 10, 10), H, 2, cfa="RGBX")
    with pytest.raises(ValueError, match="tiling"):
        super_resolve(torch.rand(1, 2, 1, 40, 40), H, 2, cfa="RGGB", tile=8, halo=2)
    with pytest.raises(ValueError, match="only used with cfa"):
        super_resolve(torch.rand(1, 2, 1, 10, 10), H, 2, demosaic_method="bilinear")
    with pytest.raises(ShapeError):
        super_resolve(torch.rand(1, 2, 1, 10, 10), H, 2, cfa="RGGB", x0=torch.rand(1, 1, 20, 20))


@pytest.mark.parametrize("method", ["ibp", "map_gmrf"])
def test_osr_beats_bilinear_demosaic_plus_bicubic(method):
    """Noise-free synthetic Bayer burst (x2, 8 frames, true motion and PSF)."""
    g = torch.Generator().manual_seed(3)
    scene = _smooth_scene(g, 72)
    sb = synthesize_burst(
        scene, 8, 2, psf=1.0, cfa="RGGB", noise_sigma=0.0, bits=None, max_shift=2.0,
        max_rotation_deg=0.5, max_scale=0.0, max_perspective=0.0, margin=4, generator=g,
    )  # fmt: skip
    z, H, gt = sb.frames, sb.H_ref_src, sb.hr
    base = upsample_to_hr(demosaic(z[:, 0], "RGGB", method="bilinear"), 2, "bicubic")
    res = super_resolve(z, H, 2, cfa="RGGB", psf=1.0, method=method, max_iter=30)
    assert res.x.shape == gt.shape
    p_base, p_osr = _psnr(base, gt), _psnr(res.x, gt)
    assert p_osr > p_base + 2.0, (p_base, p_osr)


@pytest.mark.cuda
def test_osr_cuda():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device; none is present")
    z = torch.full((1, 3, 1, 12, 12), 0.4, device="cuda")
    H = torch.eye(3, device="cuda").repeat(3, 1, 1)
    H[1, 0, 2] = 0.5
    res = super_resolve(z, H, 2, cfa="RGGB", method="ibp", max_iter=3)
    assert res.x.device.type == "cuda" and res.x.shape == (1, 3, 24, 24)
    assert torch.allclose(res.x, torch.full_like(res.x, 0.4), atol=1e-3)
