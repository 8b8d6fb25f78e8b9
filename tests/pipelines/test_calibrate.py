"""Self-calibration of the PSF width (and prior weight) by leave-one-frame-out prediction."""

from __future__ import annotations

import json

import pytest
import torch

from srtorch.core.checks import BurstError, ShapeError
from srtorch.pipelines.burst_sr import DEFAULT_CALIBRATION_OPTIONS, FALLBACK_PSF_SIGMA, enhance_burst
from srtorch.pipelines.calibrate import DEFAULT_SIGMAS, Calibration, calibrate_burst, choose_crops, crop_burst
from srtorch.pipelines.synthetic import textured_scene
from srtorch.synth import synthesize_burst

OPTS = {"max_iter": 3, "prior": "gmrf", "lam": 5e-4, "precondition": "fourier", "tau": 0.01}
SMALL = {"crop": 32, "n_crops": 2}


def _burst(sigma, seed=0, size=128, channels=1, n=6):
    g = torch.Generator().manual_seed(seed)
    scene = textured_scene(g, channels, size)
    sb = synthesize_burst(scene, n, 2, psf=sigma, noise_sigma=0.002, generator=g)
    return sb.frames[0], sb.H_ref_src[0], sb.hr[0]


class TestCalibrateBurst:
    @pytest.mark.parametrize("seed", [0, 1])
    def test_picks_the_true_sigma(self, seed):
        frames, H, _ = _burst(0.7, seed)
        cal = calibrate_burst(frames, H, 2, **SMALL, **OPTS)
        assert isinstance(cal, Calibration)
        assert abs(cal.psf_sigma - 0.7) < 0.15

    def test_orders_narrow_and_wide_psfs(self):
        narrow = calibrate_burst(*_burst(0.3)[:2], 2, **SMALL, **OPTS).psf_sigma
        wide = calibrate_burst(*_burst(1.0)[:2], 2, **SMALL, **OPTS).psf_sigma
        assert wide - narrow > 0.3

    def test_curve_shape(self):
        frames, H, _ = _burst(0.7)
        cal = calibrate_burst(frames, H, 2, **SMALL, **OPTS)
        e = cal.sigma_errors
        assert cal.sigmas == list(DEFAULT_SIGMAS) and len(e) == len(cal.sigmas)
        k = min(range(len(e)), key=e.__getitem__)
        assert 0 < k < len(e) - 1  # an interior minimum: both ends predict worse
        assert e[-1] > 2 * e[k]  # far too wide a PSF is much worse
        assert cal.sigmas[k - 1] <= cal.psf_sigma <= cal.sigmas[k + 1]  # the parabola stays in the bracket
        d = cal.to_dict()
        assert d["sigma_curve"]["mse"] == e and d["psf_sigma"] == cal.psf_sigma
        json.dumps(d)

    def test_deterministic(self):
        frames, H, _ = _burst(0.5, channels=3, size=96)
        a = calibrate_burst(frames, H, 2, **SMALL, **OPTS)
        b = calibrate_burst(frames.clone(), H.clone(), 2, **SMALL, **OPTS)
        assert a.sigma_errors == b.sigma_errors and a.psf_sigma == b.psf_sigma and a.crops == b.crops

    def test_lam_factors(self):
        frames, H, _ = _burst(0.7)
        cal = calibrate_burst(frames, H, 2, lam_factors=(0.25, 1, 4), **SMALL, **OPTS)
        assert cal.lam_source == "loo" and len(cal.lam_errors) == 3
        assert cal.lams == pytest.approx([5e-4 * f for f in (0.25, 1, 4)])
        assert min(cal.lams) <= cal.lam <= max(cal.lams)
        assert len(cal.sigmas_refine) == 3 and abs(cal.psf_sigma - 0.7) < 0.2

    def test_lam_grid_is_joint(self):
        frames, H, _ = _burst(0.7)
        sig = (0.3, 0.5, 0.7, 0.9)
        cal = calibrate_burst(frames, H, 2, sigmas=sig, lam_grid=(0.25, 1, 4), **SMALL, **OPTS)
        assert cal.lam_source == "loo" and cal.lam_grid == pytest.approx([5e-4 * f for f in (0.25, 1, 4)])
        g = cal.grid_errors
        assert len(g) == 3 and all(len(r) == len(sig) for r in g)
        # the chosen cell is the grid's minimum, sigma_errors its row; each row is the plain σ curve
        i = min(range(3), key=lambda r: min(g[r]))
        assert cal.sigma_errors == g[i]
        assert min(cal.lam_grid) <= cal.lam <= max(cal.lam_grid)
        row1 = calibrate_burst(frames, H, 2, sigmas=sig, **SMALL, **OPTS).sigma_errors
        assert g[1] == pytest.approx(row1)
        assert abs(cal.psf_sigma - 0.7) < 0.2
        assert cal.to_dict()["grid"]["mse"] == g
        keep = calibrate_burst(
            frames, H, 2, sigmas=sig, lam_grid=(0.25, 1, 4), lam_keep=True, **SMALL, **OPTS
        )
        assert keep.psf_sigma == cal.psf_sigma and keep.grid_errors == g  # the same σ choice
        assert keep.lam == pytest.approx(5e-4) and keep.lam_source == "given"  # the weight kept
        half = calibrate_burst(frames, H, 2, sigmas=sig, sigma_factor=0.5, **SMALL, **OPTS)
        plain = calibrate_burst(frames, H, 2, sigmas=sig, **SMALL, **OPTS)
        assert half.psf_sigma == pytest.approx(0.5 * plain.psf_sigma, abs=1e-4)
        with pytest.raises(ValueError, match="sigma_factor"):
            calibrate_burst(frames, H, 2, sigma_factor=0.0, **OPTS)
        with pytest.raises(ValueError, match="not both"):
            calibrate_burst(frames, H, 2, lam_grid=(1,), lam_factors=(1,), **OPTS)
        with pytest.raises(ValueError, match="lam_grid"):
            calibrate_burst(frames, H, 2, lam_grid=(-1.0,), **OPTS)

    def test_weights_and_heldout(self):
        frames, H, _ = _burst(0.7, n=5)
        w = torch.ones_like(frames[:, :1])
        cal = calibrate_burst(frames, H, 2, weights=w, n_heldout=10, **SMALL, **OPTS)
        assert cal.heldout == [1, 2, 3, 4]  # every frame but the reference
        cal0 = calibrate_burst(frames, H, 2, reference=2, n_heldout=2, **SMALL, **OPTS)
        assert 2 not in cal0.heldout and len(cal0.heldout) == 2

    def test_two_frames(self):
        frames, H, _ = _burst(0.7, n=2)
        cal = calibrate_burst(frames, H, 2, sigmas=(0.0, 0.7), **SMALL, **OPTS)
        assert cal.heldout == [1] and len(cal.sigma_errors) == 2

    def test_single_frame(self):
        frames, H, _ = _burst(0.7)
        with pytest.raises(BurstError, match="at least 2 frames"):
            calibrate_burst(frames[:1], H[:1], 2, **OPTS)

    def test_exception(self):
        frames, H, _ = _burst(0.7)
        with pytest.raises(ShapeError):
            calibrate_burst(frames[0], H, 2, **OPTS)
        with pytest.raises(ShapeError, match="H_ref_src"):
            calibrate_burst(frames, H[:3], 2, **OPTS)
        bad = frames.clone()
        bad[1, 0, 3, 3] = float("nan")
        with pytest.raises(ValueError, match="NaN|finite"):
            calibrate_burst(bad, H, 2, **OPTS)
        with pytest.raises(ValueError, match="sigmas"):
            calibrate_burst(frames, H, 2, sigmas=(-0.5, 1.0), **OPTS)
        with pytest.raises(ValueError, match="sigmas"):
            calibrate_burst(frames, H, 2, sigmas=(), **OPTS)
        with pytest.raises(ValueError, match="needs a number"):
            calibrate_burst(frames, H, 2, **{**OPTS, "lam": "auto"})
        with pytest.raises(ValueError, match="lam_factors"):
            calibrate_burst(frames, H, 2, lam_factors=(0.0, 1.0), **OPTS)
        with pytest.raises(ValueError, match="crop"):
            calibrate_burst(frames, H, 2, crop=2, **OPTS)
        with pytest.raises(BurstError, match="reference"):
            calibrate_burst(frames, H, 2, reference=9, **OPTS)
        with pytest.raises(TypeError, match="floating"):
            calibrate_burst((frames * 255).to(torch.uint8), H, 2, **OPTS)

    def test_device_and_dtype_follow_input(self):
        frames, H, _ = _burst(0.7, size=96)
        cal = calibrate_burst(frames.double(), H, 2, **SMALL, **OPTS)
        assert abs(cal.psf_sigma - 0.7) < 0.2


class TestCrops:
    def test_choose_crops_spread_and_textured(self):
        z = torch.zeros(1, 100, 100)
        z[:, 60:90, 10:40] = torch.rand(1, 30, 30, generator=torch.Generator().manual_seed(0))
        (c,) = choose_crops(z, 20, 1)
        assert 50 <= c[0] <= 70 and 0 <= c[1] <= 30
        cs = choose_crops(z, 20, 4)
        assert len(cs) == 4 and len(set(cs)) == 4
        assert choose_crops(z, 200, 4) == [(0, 0)]

    def test_crop_burst_keeps_the_geometry(self):
        g = torch.Generator().manual_seed(0)
        f = torch.rand(1, 1, 40, 40, generator=g).repeat(3, 1, 1, 1)
        H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        f[1] = torch.roll(f[0], shifts=(2, -3), dims=(-2, -1))  # frame 1 pixel p = ref pixel p + (3, -2)
        H[1, 0, 2], H[1, 1, 2] = 3.0, -2.0
        y, Hc, _ = crop_burst(f, H, [(10, 12)], 16)
        assert torch.equal(y[0, 1], y[0, 0])  # integer motion: the crops see the same pixels
        assert torch.allclose(Hc[0, 1], torch.eye(3, dtype=torch.float64))


class TestPipelineAuto:
    def test_enhance_burst_default_is_auto(self):
        frames, H, hr = _burst(0.6, channels=3, size=96, n=4)
        res = enhance_burst(frames, 2, homographies=H)
        assert res.calibration is not None and res.psf_sigma == res.calibration["psf_sigma"]
        assert "calibration" in res.timings
        d = res.to_dict()
        assert d["psf_sigma"] == res.psf_sigma and d["calibration"]["sigma_curve"]["sigma"] == list(
            DEFAULT_SIGMAS
        )
        json.dumps(d)
        assert DEFAULT_CALIBRATION_OPTIONS["lam_factors"] is None
        assert res.lam == d["calibration"]["lam_start"] / DEFAULT_CALIBRATION_OPTIONS["lam_scale"]

    def test_explicit_sigma_skips_calibration(self):
        frames, H, _ = _burst(0.6, size=112, n=3)
        res = enhance_burst(frames, 2, homographies=H, psf=0.5)
        assert res.calibration is None and res.psf_sigma == 0.5 and "calibration" not in res.timings
        res0 = enhance_burst(frames, 2, homographies=H, psf=None)
        assert res0.psf_sigma == 0.0

    def test_calibration_options_and_lam(self):
        frames, H, _ = _burst(0.6, size=112, n=3)
        res = enhance_burst(
            frames,
            2,
            homographies=H,
            calibration_options={"sigmas": (0.3, 0.6, 0.9), "lam_factors": (0.5, 1, 2)},
        )
        assert res.calibration["lam_source"] == "loo"
        assert res.lam == pytest.approx(res.calibration["lam"])
        with pytest.raises(TypeError, match="unknown calibration option"):
            enhance_burst(frames, 2, homographies=H, calibration_options={"bogus": 1})
        with pytest.raises(ValueError, match="psf"):
            enhance_burst(frames, 2, homographies=H, psf="guess")

    def test_calibration_weight_follows_the_noise(self):
        """``lam_cap=False``: the criterion's weight is the noise law past its cap; ``lam_noise_ref``: its
        fraction of the law grows with the noise estimate (clipped to [1/4, 4] x ``lam_scale``)."""
        from srtorch.pipelines.burst_sr import AUTO_LAM, auto_lam, calibrate_psf, estimate_noise_sigma

        g = torch.Generator().manual_seed(0)
        sb = synthesize_burst(textured_scene(g, 1, 96), 4, 2, psf=0.5, noise_sigma=0.03, generator=g)
        f, H = sb.frames[0], sb.H_ref_src[0]
        s = estimate_noise_sigma(f[0])
        law = AUTO_LAM["lam0"] * (s / AUTO_LAM["sigma0"]) ** 2
        assert law > AUTO_LAM["hi"]  # noisy enough for the cap to act
        small = {"crop": 32, "n_crops": 1, "sigmas": (0.4, 0.8), "lam_scale": 0.1}
        capped, lam = calibrate_psf(f, H, 2, lam_cap=True, lam_noise_ref=None, **small)
        assert capped.options["lam"] == pytest.approx(0.1 * auto_lam(s)) and capped.lam_scale == 0.1
        assert lam == "auto"  # the final solve keeps the noise law
        nocap, _ = calibrate_psf(f, H, 2, lam_cap=False, lam_noise_ref=None, **small)
        assert nocap.options["lam"] == pytest.approx(0.1 * law) and nocap.to_dict()["lam_scale"] == 0.1
        for ref in (0.01, 0.5 * s, 100.0):
            c, _ = calibrate_psf(f, H, 2, lam_cap=False, lam_noise_ref=ref, **small)
            assert c.lam_scale == pytest.approx(0.1 * min(max(s / ref, 0.25), 4.0))
            assert c.options["lam"] == pytest.approx(c.lam_scale * law)
        explicit, _ = calibrate_psf(f, H, 2, lam=0.02, lam_cap=False, lam_noise_ref=0.01, **small)
        assert explicit.options["lam"] == pytest.approx(0.002) and explicit.lam_scale == 0.1
        for bad in (0, -1.0, float("nan"), "x"):
            with pytest.raises(ValueError, match="lam_noise_ref"):
                calibrate_psf(f, H, 2, lam_noise_ref=bad, **small)
        res = enhance_burst(f, 2, homographies=H, calibration_options={**small, "lam_cap": False})
        assert res.lam == pytest.approx(auto_lam(s)) and res.calibration["lam_scale"] is not None

    def test_single_usable_frame_falls_back(self):
        frames, H, _ = _burst(0.6, size=64, n=3)
        H = H.clone()
        H[1:] = float("nan")  # only the reference is usable
        res = enhance_burst(frames, 2, homographies=H)
        assert (
            res.calibration == {"skipped": "fewer than 3 usable frames"}
            and res.psf_sigma == FALLBACK_PSF_SIGMA
        )
        f2, H2, _ = _burst(0.6, size=40, n=4)
        small = enhance_burst(f2, 2, homographies=H2)
        assert "smaller than" in small.calibration["skipped"] and small.psf_sigma == FALLBACK_PSF_SIGMA


@pytest.mark.cuda
def test_calibrate_on_cuda():
    frames, H, _ = _burst(0.7)
    cpu = calibrate_burst(frames, H, 2, **SMALL, **OPTS)
    gpu = calibrate_burst(frames.cuda(), H.cuda(), 2, **SMALL, **OPTS)
    assert gpu.crops == cpu.crops and abs(gpu.psf_sigma - cpu.psf_sigma) < 0.02
    res = enhance_burst(frames.cuda(), 2, homographies=H.cuda(), robust=False)
    assert res.image.is_cuda and res.calibration is not None
