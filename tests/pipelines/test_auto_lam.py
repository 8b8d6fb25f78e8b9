"""The noise-aware prior weight of the pipeline's default solver (``lam="auto"``), and the
robust stage's warp kernel."""

from __future__ import annotations

import json
import math

import pytest
import torch

import srtorch.solvers
from srtorch.pipelines.burst_sr import (
    AUTO_LAM,
    DEFAULT_ROBUST_OPTIONS,
    DEFAULT_SOLVER_OPTIONS,
    auto_lam,
    enhance_burst,
    estimate_noise_sigma,
    intensity_domain_sr,
    resolve_lam,
)
from srtorch.pipelines.synthetic import textured_scene
from srtorch.synth import synthesize_burst

#: the session-3 default, before lam="auto"
OLD_OPTIONS = {
    "prior": "gmrf",
    "lam": 0.01,
    "precondition": "fourier",
    "tau": 0.01,
    "max_iter": 3,
    "track": False,
}


def _flat_and_texture(seed=0, size=128):
    """An HR scene whose left half is flat grey and right half a smooth texture."""
    g = torch.Generator().manual_seed(seed)
    hr = textured_scene(g, 3, size)
    hr[..., : size // 2] = 0.45
    return hr, g


def _burst(noise, bits=8, seed=0, size=96):
    g = torch.Generator().manual_seed(seed)
    scene = textured_scene(g, 3, size)
    sb = synthesize_burst(scene, 6, 2, psf=1.0, noise_sigma=noise, bits=bits, generator=g)
    return sb.frames[0], sb.H_ref_src[0], sb.hr[0]


def test_default_is_auto():
    assert DEFAULT_SOLVER_OPTIONS["lam"] == "auto"
    assert {k: v for k, v in DEFAULT_SOLVER_OPTIONS.items() if k != "lam"} == {
        k: v for k, v in OLD_OPTIONS.items() if k != "lam"
    }


def test_law_is_quadratic_monotone_and_clipped():
    a = AUTO_LAM
    assert auto_lam(a["sigma0"]) == pytest.approx(a["lam0"])
    s = torch.linspace(0, 0.1, 201).tolist()
    lams = [auto_lam(v) for v in s]
    assert all(x <= y for x, y in zip(lams, lams[1:], strict=False))  # monotone in sigma
    assert min(lams) == a["lo"] and max(lams) == a["hi"]  # clipped at both ends
    assert auto_lam(0.0) == a["lo"] and auto_lam(1.0) == a["hi"]
    mid = a["sigma0"] * 0.9  # inside the band: lam ~ sigma^2
    assert auto_lam(mid) == pytest.approx(a["lam0"] * 0.81)
    assert auto_lam(mid * 1.1) / auto_lam(mid) == pytest.approx(1.21)
    assert auto_lam(0.01, lam0=1.0, sigma0=0.01, lo=0.0, hi=10.0) == pytest.approx(1.0)


@pytest.mark.parametrize("bits", [8, None])
@pytest.mark.parametrize("sigma", [0.005, 0.01, 0.02])
def test_sigma_hat_close_to_the_truth_on_flat_and_texture(sigma, bits):
    hr, g = _flat_and_texture()
    sb = synthesize_burst(hr, 4, 2, psf=1.0, noise_sigma=sigma, bits=bits, generator=g)
    s = estimate_noise_sigma(sb.frames[0, 0])
    # the texture leaks into Immerkaer's estimate (0.003 on the noiseless frame): an
    # over-estimate of at most ~0.0015 at low noise, within 10 % from sigma 0.01 up
    assert sigma <= s < sigma + max(0.1 * sigma, 0.0016), (s, sigma)


def test_sigma_hat_of_a_noiseless_8bit_frame_is_small():
    hr, g = _flat_and_texture()
    sb = synthesize_burst(hr, 2, 2, psf=1.0, noise_sigma=0.0, bits=8, generator=g)
    assert estimate_noise_sigma(sb.frames[0, 0]) < 0.0035  # quantisation and texture: lam -> lo
    assert resolve_lam("auto", sb.frames[0, 0])[0] == AUTO_LAM["lo"]


def test_numeric_lam_is_bit_identical_to_before():
    frames, H, _ = _burst(0.01, size=64)
    ref = torch.rand(3, 16, 16)
    lam, s = resolve_lam(0.01, ref)
    assert lam == 0.01 and s is None
    new = enhance_burst(frames, 2, homographies=H, lam=0.01)
    old = enhance_burst(
        frames, 2, homographies=H, method="cg", robust_options=dict(DEFAULT_ROBUST_OPTIONS), **OLD_OPTIONS
    )
    assert torch.equal(new.image, old.image)
    assert new.lam == 0.01 and new.noise_sigma is None
    assert new.sr_info["options"]["lam"] == 0.01


def test_auto_records_sigma_and_lam_and_follows_the_noise():
    runs = {}
    for noise in (0.0025, 0.02):
        frames, H, gt = _burst(noise, size=64)
        out = enhance_burst(frames, 2, homographies=H)
        assert out.noise_sigma == pytest.approx(estimate_noise_sigma(frames[0]))
        assert out.lam == pytest.approx(auto_lam(out.noise_sigma))
        d = out.to_dict()
        assert d["lam"] == out.lam and d["noise_sigma"] == out.noise_sigma
        assert d["solver"]["options"]["lam"] == "auto" and d["solver"]["lam"] == out.lam
        json.dumps(d)
        # the same as giving the resolved number
        fixed = enhance_burst(frames, 2, homographies=H, lam=out.lam)
        assert torch.equal(out.image, fixed.image)
        runs[noise] = out
    assert runs[0.0025].lam < runs[0.02].lam
    assert abs(runs[0.02].noise_sigma - 0.02) < 0.004


def test_auto_in_intensity_domain_sr_and_with_a_named_method():
    frames, H, _ = _burst(0.01, size=48)
    res, ex = intensity_domain_sr(
        frames, H.float(), 2, photometric="none", method="map_gmrf", lam="auto", max_iter=2
    )
    assert ex["lam"] == pytest.approx(auto_lam(ex["noise_sigma"])) and math.isfinite(ex["noise_sigma"])
    _, ex2 = intensity_domain_sr(frames, H.float(), 2, photometric="none", method="sd", max_iter=2)
    assert ex2["lam"] is None and ex2["noise_sigma"] is None


@pytest.mark.parametrize(
    ("lam", "err", "match"),
    [("bogus", ValueError, "lam"), (-0.1, ValueError, ">= 0"), (float("nan"), ValueError, "finite"),
     ([0.1], TypeError, "lam"), (True, TypeError, "lam")],
)  # fmt: skip
def test_bad_lam_raises(lam, err, match):
    frames, H, _ = _burst(0.01, size=32)
    with pytest.raises(err, match=match):
        enhance_burst(frames, 2, homographies=H, lam=lam)


def test_auto_is_refused_in_the_irradiance_domain():
    frames, H, _ = _burst(0.01, size=32)
    with pytest.raises(ValueError, match="intensity domain"):
        enhance_burst(frames, 2, homographies=H, hdr=True, exposure_s=[1.0] * 6, lam="auto")


def test_auto_lam_rejects_bad_sigma():
    with pytest.raises(ValueError, match="sigma"):
        auto_lam(float("nan"))
    with pytest.raises(ValueError, match="sigma"):
        auto_lam(-1.0)


@pytest.mark.parametrize("tile", [0, 12])
def test_robust_prediction_uses_the_solvers_interpolation(monkeypatch, tile):
    from srtorch.pipelines.robust import robust_super_resolve

    seen = []
    real = srtorch.solvers.make_operator

    def spy(*a, **k):
        seen.append(k.get("interpolation", "bilinear"))
        return real(*a, **k)

    monkeypatch.setattr(srtorch.solvers, "make_operator", spy)
    g = torch.Generator().manual_seed(1)
    y = torch.rand(1, 3, 1, 40, 40, generator=g)
    H = torch.eye(3).repeat(3, 1, 1)
    H[1, 0, 2], H[2, 1, 2] = 0.4, -0.3
    robust_super_resolve(y, H, 2, max_iter=2, interpolation="bicubic", tile=tile, halo=4)
    assert seen and set(seen) == {"bicubic"}, seen
    seen.clear()
    robust_super_resolve(y, H, 2, max_iter=2, tile=tile, halo=4)
    assert seen and set(seen) == {"bilinear"}, seen


@pytest.mark.cuda
def test_auto_lam_on_cuda():
    frames, H, _ = _burst(0.01, size=48)
    cpu = enhance_burst(frames, 2, homographies=H)
    gpu = enhance_burst(frames.cuda(), 2, homographies=H.cuda())
    assert gpu.image.is_cuda and gpu.lam == pytest.approx(cpu.lam, rel=1e-4)
    assert float((gpu.image.cpu() - cpu.image).abs().max()) < 1e-3


def test_super_resolve_refuses_auto_with_a_pointer_to_resolve_lam():
    """``lam="auto"`` is a pipeline option: the front door says so instead of a comparison error."""
    frames, H, _ = _burst(0.01, size=32)
    with pytest.raises(ValueError, match="resolve_lam"):
        srtorch.solvers.super_resolve(frames[None], H.float()[None], 2, method="cg", **DEFAULT_SOLVER_OPTIONS)
    lam, _ = resolve_lam("auto", frames[0])
    opts = {**DEFAULT_SOLVER_OPTIONS, "lam": lam}
    res = srtorch.solvers.super_resolve(frames[None], H.float()[None], 2, method="cg", **opts)
    assert res.x.shape == (1, 3, 32, 32) and bool(torch.isfinite(res.x).all())


def test_default_solver_refuses_lam_none():
    """An explicit lam=None would override 'auto' and reach cg, which needs a number: one clear error."""
    from srtorch.pipelines.burst_sr import enhance_burst

    frames = torch.rand(3, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    H = torch.eye(3).expand(3, 3, 3)
    with pytest.raises(ValueError, match="lam=None"):
        enhance_burst(frames, 2, homographies=H, lam=None)


@pytest.mark.parametrize(
    ("method", "want"), [("map_tgv", 3e-4), ("map_nltgv", 2.5e-4), ("sd", None), ("map_gmrf", None)]
)
def test_named_method_records_its_own_default_lam(method, want):
    """Without a lam option the result records the solver's numeric default (None where it has none)."""
    from srtorch.pipelines.burst_sr import enhance_burst

    frames = torch.rand(3, 3, 12, 12, generator=torch.Generator().manual_seed(1))
    H = torch.eye(3).expand(3, 3, 3)
    res = enhance_burst(frames, 2, homographies=H, method=method, max_iter=1, robust=False)
    assert res.lam == want
    assert res.noise_sigma is None
