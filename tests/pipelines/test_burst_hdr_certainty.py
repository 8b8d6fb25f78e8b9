"""Session-3 certainties of the intensity-domain SR and (f) in the reference's tonal range."""

from __future__ import annotations

import pytest
import torch

from srtorch.core.checks import BurstError
from srtorch.photometric.imf import imf_from_crf
from srtorch.photometric.response import CameraResponse
from srtorch.pipelines.burst_hdr import (
    irradiance_domain_sr,
    mapping_noise_certainty,
    reference_tonal_range,
    saturation_ring_certainty,
)
from srtorch.pipelines.burst_sr import PhotometricModel, certainty_weights, intensity_domain_sr
from srtorch.pipelines.synthetic import synthetic_photometric_burst, textured_scene

T = [1.0, 0.25, 0.5, 2.0, 4.0, 1.0]
PSF = 0.65


@pytest.fixture(scope="module")
def bright():
    g = torch.Generator().manual_seed(5)
    crf = CameraResponse.gamma(2.2, channels=3)
    q = crf.inverse(textured_scene(g, 3, 64)) * 2.0  # the reference clips in the highlights
    return synthetic_photometric_burst(q, 2, T, crf, psf_sigma=PSF, noise_std=0.5 / 255, generator=g)


def test_reference_tonal_range_inverts_the_response():
    crf = CameraResponse.gamma(2.2, channels=1)
    z = torch.linspace(0.02, 0.98, 50).view(1, 1, 50)
    for t in (0.5, 2.0):
        back = reference_tonal_range(crf.inverse(z) / t, crf, t)
        assert torch.allclose(back, z, atol=2e-3)
    assert float(reference_tonal_range(torch.full((1, 1, 1), 9.0), crf, 1.0)) == 1.0  # clips
    with pytest.raises(BurstError, match="> 0"):
        reference_tonal_range(z, crf, 0.0)


def test_ring_drops_the_neighbours_of_clipped_reference_pixels():
    z = torch.full((2, 3, 7, 7), 0.5)
    z[:, 1, 3, 3] = 1.0  # clipped in channel 1 only
    H = torch.eye(3).repeat(2, 1, 1)
    H[1, 0, 2] = 2.0  # frame 1's pixel x is the reference's x + 2
    W = saturation_ring_certainty(z, H, torch.ones_like(z))
    ring = torch.ones(7, 7)
    ring[2:5, 2:5] = 0.0
    ring[3, 3] = 1.0  # the clipped pixel keeps its (hat) certainty
    assert torch.equal(W[0, 1], ring) and bool((W[:, [0, 2]] == 1).all())
    assert torch.equal(W[1, 1, :, :5], ring[:, 2:])  # warped into frame 1
    half = saturation_ring_certainty(z, H, torch.ones_like(z), ring_weight=0.5, radius=2)
    assert float(half[0, 1, 1, 1]) == 0.5 and float(half[0, 1, 0, 0]) == 1.0
    with pytest.raises(ValueError, match="radius"):
        saturation_ring_certainty(z, H, torch.ones_like(z), radius=0)


def test_noise_weight_is_the_inverse_squared_imf_slope():
    crf = CameraResponse.gamma(2.0, channels=1)
    luts = torch.stack([imf_from_crf(crf, 1.0), imf_from_crf(crf, 4.0), imf_from_crf(crf, 0.25)])
    z = torch.full((3, 1, 2, 2), 0.2)  # slopes at 0.2: 1, 2 (z -> 2z), 0.5 (z -> z/2)
    W = mapping_noise_certainty(z, PhotometricModel("imf", luts=luts), torch.ones_like(z), smooth=1)
    assert W[:, 0, 0, 0].tolist() == pytest.approx([1.0, 0.25, 4.0], rel=0.02)
    capped = mapping_noise_certainty(z, luts, torch.ones_like(z), floor=0.8, smooth=1)
    assert float(capped[2, 0, 0, 0]) == pytest.approx(1 / 0.64, rel=1e-4)
    with pytest.raises(BurstError, match="IMF tables"):
        mapping_noise_certainty(z, luts[:2], torch.ones_like(z))
    with pytest.raises(ValueError, match="floor"):
        mapping_noise_certainty(z, luts, torch.ones_like(z), floor=0.0)


def _psnr(x, t, b=4):
    return float(-10 * torch.log10(((x.clamp(0, 1) - t)[:, b:-b, b:-b] ** 2).mean()))


def test_session3_certainty_beats_the_hat_on_a_clipped_burst(bright):
    sb = bright
    H = sb.H_ref_src.float()
    hat = certainty_weights(sb.frames, "hat")
    kw = dict(method="map_tv", lam=1e-4, psf=PSF, max_iter=10)
    res, ex = intensity_domain_sr(sb.frames, H, 2, photometric="imf", weights=hat, **kw)
    pm = ex["model"]
    W = saturation_ring_certainty(sb.frames, H, mapping_noise_certainty(sb.frames, pm, hat))
    res2, _ = intensity_domain_sr(sb.frames, H, 2, photometric=pm, weights=W, **kw)
    p_hat, p_new = _psnr(res.x[0], sb.truth), _psnr(res2.x[0], sb.truth)
    assert p_new > p_hat + 0.2, (p_hat, p_new)


def test_sr_hdr_in_the_reference_range_beats_bicubic(bright):
    from srtorch.operators import upsample_to_hr

    sb = bright
    out = irradiance_domain_sr(
        sb.frames, sb.H_ref_src.float(), 2, T, crf=sb.crf, method="map_tv", lam=1e-4, psf=PSF, max_iter=10
    )
    x = out["reference_range"]
    assert x.shape == sb.truth.shape and float(x.min()) >= 0 and float(x.max()) <= 1
    bic = upsample_to_hr(sb.frames[:1], 2)[0]
    assert _psnr(x, sb.truth) > _psnr(bic, sb.truth) + 1.0


@pytest.mark.cuda
def test_certainties_cuda(bright):
    sb = bright
    f, H = sb.frames.cuda(), sb.H_ref_src.float().cuda()
    luts = torch.stack([imf_from_crf(sb.crf, 1.0 / t) for t in T]).cuda()
    W = saturation_ring_certainty(f, H, mapping_noise_certainty(f, luts, certainty_weights(f, "hat")))
    assert W.is_cuda and W.shape == f.shape
    out = irradiance_domain_sr(f, H, 2, T, crf=sb.crf.cuda(), max_iter=2)
    assert out["reference_range"].is_cuda
