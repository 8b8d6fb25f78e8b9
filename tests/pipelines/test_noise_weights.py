"""Exposure-diverse bursts: the data weights of mapped frames follow their noise (session 8, issue 14).

A frame mapped into the reference's tonal range by an IMF of slope ``g'`` carries ``g'²`` times the
reference's noise variance; its data weight (and its held-out error in the PSF calibration) is its
certainty times ``min(1 / max(g'(z), 0.5)², 1)``. Equal-exposure bursts are untouched.
"""

from __future__ import annotations

import pytest
import torch

from srtorch.pipelines import stages
from srtorch.pipelines.burst_sr import (
    DEFAULT_CALIBRATION_OPTIONS,
    DEFAULT_SOLVER_OPTIONS,
    PhotometricModel,
    calibrate_psf,
    certainty_weights,
    data_weights,
    enhance_burst,
    estimate_photometric,
    intensity_domain_sr,
    resolve_lam,
)
from srtorch.pipelines.calibrate import calibrate_burst
from srtorch.pipelines.synthetic import synthetic_photometric_burst, textured_scene
from srtorch.synth import synthesize_burst

EXPOSURES = [1.0, 0.25, 4.0, 0.5, 1.0]
L = torch.linspace(0, 1, 256)


@pytest.fixture(scope="module")
def diverse():
    g = torch.Generator().manual_seed(3)
    q = textured_scene(g, 1, 128) ** 2.2
    return synthetic_photometric_burst(q, 2, EXPOSURES, psf_sigma=0.6, noise_std=0.01, generator=g)


@pytest.fixture
def weights_off(monkeypatch):
    monkeypatch.setattr(stages, "MAPPED_NOISE_WEIGHTS", None)


def _true_model(exposures):
    luts = torch.stack([((1 / t) ** (1 / 2.2) * L).clamp(max=1) for t in exposures])[:, None]
    return PhotometricModel("imf", luts=luts, reference=0)


def test_dark_frames_weighted_by_inverse_slope_squared(diverse):
    z = diverse.frames
    pm = _true_model(EXPOSURES)
    W, C = data_weights(z, "hat", pm), certainty_weights(z, "hat")
    for i, t in enumerate(EXPOSURES):
        top = min(0.9, t ** (1 / 2.2) - 0.05)  # inside the hat and the table's unclipped, smoothed slope
        mid = (z[i] > 0.08) & (z[i] < top)
        ratio = (W[i][mid] / C[i][mid]).double()
        expect = min(t ** (2 / 2.2), 1.0)  # slope (1/t)^(1/2.2) > 1: noisier; brighter frames: capped at 1
        assert ratio.numel() > 20 and torch.allclose(ratio, torch.full_like(ratio, expect), rtol=2e-3), i


def test_reference_and_unit_weights_keep_their_meaning(diverse):
    z = diverse.frames
    pm = _true_model(EXPOSURES)
    W = data_weights(z, "hat", pm)
    assert torch.equal(W[0], certainty_weights(z, "hat")[0])  # the reference's noise is the unit
    assert torch.equal(data_weights(z, "unit", pm), torch.ones_like(z))  # plain least squares stays plain
    assert torch.equal(data_weights(z, "hat", None), certainty_weights(z, "hat"))
    assert torch.equal(data_weights(z, "hat", PhotometricModel("none")), certainty_weights(z, "hat"))


def test_switch_off(diverse, weights_off):
    z = diverse.frames
    assert _true_model(EXPOSURES).noise_weights(z) is None
    assert torch.equal(data_weights(z, "hat", _true_model(EXPOSURES)), certainty_weights(z, "hat"))


def test_estimated_imf_gives_the_slope(diverse):
    """The histogram IMF of the pipeline recovers the weights of the true mapping in the mid-tones."""
    z, H = diverse.frames, diverse.H_ref_src.float()
    pm = estimate_photometric(z, H, 0, "imf")
    W, Wt = pm.noise_weights(z), _true_model(EXPOSURES).noise_weights(z)
    mid = (z > 0.15) & (z < 0.35)
    for i in (1, 3):  # the darker frames
        assert float((W[i][mid[i]] - Wt[i][mid[i]]).abs().median()) < 0.1


def test_solve_and_calibration_use_them(diverse):
    z, H = diverse.frames, diverse.H_ref_src.float()
    pm = estimate_photometric(z, H, 0, "imf")
    out = intensity_domain_sr(z, H, 2, photometric=pm, method="cg", psf=0.6, max_iter=2)
    assert torch.equal(out.weights, data_weights(z, "hat", pm))
    small = {"crop": 32, "n_crops": 2, "sigmas": (0.4, 0.8)}
    cal, _ = calibrate_psf(z, H, 2, model=pm, **small)
    opts = {k: v for k, v in DEFAULT_CALIBRATION_OPTIONS.items() if k not in ("lam_scale", "motion_crops")}
    lam = resolve_lam("auto", z[0])[0] * DEFAULT_CALIBRATION_OPTIONS["lam_scale"]
    W = data_weights(z, "hat", pm)
    if DEFAULT_CALIBRATION_OPTIONS.get("motion_crops"):  # the crops calibrate_psf places
        from srtorch.pipelines.burst_sr import motion_explained_map

        opts["crop_weight"] = motion_explained_map(pm.apply(z), H, 0, W)
    ref = calibrate_burst(pm.apply(z), H, 2, weights=W, method="cg",
                          **{**opts, **small}, **{**DEFAULT_SOLVER_OPTIONS, "lam": lam})  # fmt: skip
    assert cal.sigma_errors == ref.sigma_errors


def test_equal_exposure_bursts_untouched(monkeypatch):
    g = torch.Generator().manual_seed(0)
    sb = synthesize_burst(textured_scene(g, 1, 128), 4, 2, psf=0.6, noise_sigma=0.01, bits=8, generator=g)
    kw = {"homographies": sb.H_ref_src[0], "calibration_options": {"crop": 32, "n_crops": 2}}
    a = enhance_burst(sb.frames[0], 2, **kw)
    monkeypatch.setattr(stages, "MAPPED_NOISE_WEIGHTS", None)
    b = enhance_burst(sb.frames[0], 2, **kw)
    assert a.photometric == "none"
    assert torch.equal(a.image, b.image) and a.psf_sigma == b.psf_sigma


def test_path_choice_and_blend_support_keep_the_certainty(diverse, monkeypatch):
    """The noise weights act in the calibration and the final solve only: the path choice (and the
    ``map_blend`` support fraction) count frames by certainty x robust weights, so at a given σ the
    choice is the same with and without them, while the final solve differs."""
    z, H = diverse.frames, diverse.H_ref_src.float()
    a = enhance_burst(z, 2, homographies=H, psf=0.6)
    monkeypatch.setattr(stages, "MAPPED_NOISE_WEIGHTS", None)
    b = enhance_burst(z, 2, homographies=H, psf=0.6)
    assert a.photometric == "imf"
    assert a.path_choice["path"] == b.path_choice["path"] and a.path_choice["mse"] == b.path_choice["mse"]
    assert not torch.equal(a.image, b.image)
    assert float((a.weights - b.weights).abs().max()) > 0.1  # the final solve's weights carry them
