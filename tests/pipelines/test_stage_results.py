"""One result type per SR stage: frozen dataclasses that still read as the old tuple / dicts."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from srtorch.photometric.response import CameraResponse
from srtorch.pipelines.burst_hdr import IrradianceSR, irradiance_domain_sr, reference_range_sr
from srtorch.pipelines.stages import IntensitySR, intensity_domain_sr
from srtorch.pipelines.synthetic import synthetic_photometric_burst, textured_scene

T = [1.0, 0.5, 2.0]


@pytest.fixture(scope="module")
def burst():
    g = torch.Generator().manual_seed(0)
    crf = CameraResponse.gamma(2.2, channels=1)
    return synthetic_photometric_burst(textured_scene(g, 1, 32), 2, T, crf, generator=g)


def test_intensity_result(burst):
    out = intensity_domain_sr(burst.frames, burst.H_ref_src.float(), 2, photometric="imf", max_iter=2)
    assert isinstance(out, IntensitySR) and out.sr.x.shape == (1, 1, 32, 32)
    assert out.weights.shape == burst.frames.shape and out.dropped == [] and out.robust_weights is None
    res, ex = out  # the (SRResult, extras) of before
    assert res is out.sr and ex["model"] is out.model and ex.get("lam") == out.lam
    assert set(ex.keys()) >= {
        "model",
        "mapped",
        "weights",
        "robust_weights",
        "robust_info",
        "lam",
        "noise_sigma",
    }
    with pytest.raises(KeyError):
        ex["nope"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.lam = 1.0


def test_intensity_result_robust(burst):
    out = intensity_domain_sr(
        burst.frames, burst.H_ref_src.float(), 2, photometric="imf", robust=True, max_iter=2
    )
    assert out.robust_weights is not None and out.dropped == list(out.robust_info["dropped"][0])


def test_irradiance_result(burst):
    H = burst.H_ref_src.float()
    out = irradiance_domain_sr(burst.frames, H, 2, T, crf=burst.crf, max_iter=2)
    assert isinstance(out, IrradianceSR) and out.radiance.shape == (1, 32, 32) and out.image is None
    assert out["radiance"] is out.radiance and out.get("robust_dropped") == [] and out.get("nope", 3) == 3
    assert float(out.tonemapped.max()) <= 1.0 and out.sr.x.shape == (1, 1, 32, 32)
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.radiance = out.x0_radiance
    rr = reference_range_sr(burst.frames, H, 2, T, burst.crf, max_iter=2)
    assert isinstance(rr, IrradianceSR) and torch.equal(rr.image, rr.reference_range)
