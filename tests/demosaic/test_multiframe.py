"""Tests of multi-frame POCS demosaicking (srtorch.demosaic.demosaic_multiframe)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from srtorch.core.checks import BurstError, ShapeError
from srtorch.demosaic import demosaic, demosaic_multiframe, mosaic, noise_adapted_settings


def make_bayer_burst(rgb, shifts, pattern="RGGB", sigma=0.01, generator=None):
    """Own small generator: frame(p) = ref(H_ref_src p) for translations, then mosaic + noise.

    ``rgb`` (1, 3, H, W); ``shifts`` list of (tx, ty). Returns (burst (1, N, 1, H, W), H (1, N, 3, 3)).
    """
    from kornia.geometry.transform import warp_perspective

    n = len(shifts)
    H = torch.eye(3, dtype=rgb.dtype).repeat(n, 1, 1)
    H[:, 0, 2] = torch.tensor([s[0] for s in shifts], dtype=rgb.dtype)
    H[:, 1, 2] = torch.tensor([s[1] for s in shifts], dtype=rgb.dtype)
    frames = warp_perspective(
        rgb.expand(n, -1, -1, -1), torch.linalg.inv(H), rgb.shape[-2:], align_corners=True
    )
    z = mosaic(frames, pattern)
    if sigma:
        z = z + sigma * torch.randn(z.shape, generator=generator, dtype=z.dtype)
    return z[None], H[None]


def _crop(data_dir, size=48):
    import cv2

    im = cv2.imread(str(data_dir / "kodak24" / "kodim08.png"))[:, :, ::-1]
    im = np.ascontiguousarray(im[100 : 100 + size, 300 : 300 + size])
    return torch.from_numpy(im / 255.0).permute(2, 0, 1)[None].float()


def _psnr(a, b, border=6):
    mse = ((a.clamp(0, 1) - b)[..., border:-border, border:-border] ** 2).mean()
    return float(10 * torch.log10(1 / mse))


SHIFTS = [(0.0, 0.0), (0.5, 0.25), (-0.7, 0.4), (1.3, -0.6), (0.2, -1.1), (-1.4, -0.3)]


class TestDemosaicMultiframe:
    def test_smoke(self, rng):
        rgb = torch.rand(1, 3, 10, 11, generator=rng)
        burst, H = make_bayer_burst(rgb, SHIFTS[:3], generator=rng)
        out = demosaic_multiframe(burst.expand(2, -1, -1, -1, -1), H.expand(2, -1, -1, -1), "RGGB")
        assert out.shape == (2, 3, 10, 11) and out.dtype == torch.float32

    @pytest.mark.parametrize("pattern", ["RGGB", "GBRG"])
    def test_constant_colour_exact(self, pattern):
        colour = torch.tensor([0.2, 0.6, 0.4], dtype=torch.float64).view(1, 3, 1, 1)
        rgb = colour.expand(1, 3, 9, 12)
        burst, H = make_bayer_burst(rgb, SHIFTS[:4], pattern, sigma=0.0)
        # the warped frames are constant only inside: replace the zero-filled borders
        burst = mosaic(rgb, pattern)[:, None].expand(1, 4, 1, 9, 12)
        out = demosaic_multiframe(burst, H, pattern)
        torch.testing.assert_close(out, rgb, atol=1e-9, rtol=0)

    def test_beats_single_frame(self, data_dir):
        gen = torch.Generator().manual_seed(7)
        rgb = _crop(data_dir)
        burst, H = make_bayer_burst(rgb, SHIFTS, sigma=0.01, generator=gen)
        single = demosaic(burst[:, 0], "RGGB", method="gevrekci2009")
        multi = demosaic_multiframe(burst, H, "RGGB", settings="dissertation")
        no_cc = demosaic_multiframe(burst, H, "RGGB", settings="dissertation", consistency=False)
        p_single, p_multi, p_nocc = _psnr(single, rgb), _psnr(multi, rgb), _psnr(no_cc, rgb)
        assert p_multi > p_single + 2.0, (p_single, p_multi)
        assert p_multi >= p_nocc - 0.05, (p_nocc, p_multi)

    def test_green_shrinkage_reduces_noise(self):
        # t_g (noise-level shrinkage of green before each re-averaging) stops the
        # back-projections from amplifying the noise: on a noisy flat burst green gets closer
        gen = torch.Generator().manual_seed(11)
        rgb = torch.tensor([0.4, 0.5, 0.6]).view(1, 3, 1, 1).expand(1, 3, 40, 40)
        _, H = make_bayer_burst(rgb, SHIFTS, sigma=0.0)
        burst = mosaic(rgb, "RGGB")[:, None].expand(1, len(SHIFTS), 1, 40, 40)
        burst = burst + 0.01 * torch.randn(burst.shape, generator=gen)
        plain = demosaic_multiframe(burst, H, "RGGB", settings="dissertation", n_iter=2, t_d=0.0)
        shrunk = demosaic_multiframe(burst, H, "RGGB", settings="dissertation", n_iter=2, t_d=0.0, t_g=0.002)
        assert _psnr(shrunk[:, 1:2], rgb[:, 1:2]) > _psnr(plain[:, 1:2], rgb[:, 1:2]) + 0.3

    @pytest.mark.parametrize("size", [(5, 6), (17, 24)])
    def test_green_shrinkage_is_clamped_subbands(self, size):
        # one filter-bank pass: G - sum_k U_k clamp(W_k G, t_g) (the subband definition)
        from srtorch.demosaic.gunturk2002 import subband_analysis, subband_synthesis
        from srtorch.demosaic.multiframe import _shrink_green

        gen = torch.Generator().manual_seed(5)
        x = torch.rand(2, 3, *size, generator=gen, dtype=torch.float64)
        t_g = 0.02
        g = x[:, 1:2]
        want = g - subband_synthesis(subband_analysis(g)[:, :, 1:].clamp(-t_g, t_g))
        out = _shrink_green(x, t_g)
        torch.testing.assert_close(out[:, 1:2], want, atol=1e-12, rtol=0)
        torch.testing.assert_close(out[:, 0::2], x[:, 0::2], atol=0, rtol=0)

    def test_options_keep_constant_colour(self):
        colour = torch.tensor([0.3, 0.5, 0.7], dtype=torch.float64).view(1, 3, 1, 1)
        rgb = colour.expand(1, 3, 10, 10)
        _, H = make_bayer_burst(rgb, SHIFTS[:3], sigma=0.0)
        burst = mosaic(rgb, "RGGB")[:, None].expand(1, 3, 1, 10, 10)
        out = demosaic_multiframe(burst, H, "RGGB", t_g=0.01, t_r=0.01, n_iter=2)
        torch.testing.assert_close(out, rgb, atol=1e-9, rtol=0)

    def test_noise_adapted_beats_dissertation_parameters_on_noisy_burst(self, data_dir):
        # own generator (kornia warps, not srtorch.synth), a Kodak crop at sigma = 0.01
        gen = torch.Generator().manual_seed(3)
        rgb = _crop(data_dir, 64)
        burst, H = make_bayer_burst(rgb, SHIFTS, sigma=0.01, generator=gen)
        default = demosaic_multiframe(burst, H, "RGGB", settings="dissertation")
        adapted = demosaic_multiframe(burst, H, "RGGB", **noise_adapted_settings(0.01))
        assert _psnr(adapted, rgb) > _psnr(default, rgb) + 0.5, (_psnr(default, rgb), _psnr(adapted, rgb))

    def test_noise_adapted_settings(self):
        s = noise_adapted_settings(0.02)
        assert s["t_g"] == pytest.approx(0.002) and s["t_o_rb"] == pytest.approx(0.004)
        assert s["consistency"] is False and s["t_d"] == 0.0
        for bad in (0.0, -0.01, float("nan"), float("inf")):
            with pytest.raises(ValueError, match="noise_sigma must be a positive finite"):
                noise_adapted_settings(bad)

    def test_t_o_rb(self, rng):
        rgb = torch.rand(1, 3, 12, 12, generator=rng, dtype=torch.float64)
        burst, H = make_bayer_burst(rgb, SHIFTS[:4], sigma=0.01, generator=rng)
        d = {"settings": "dissertation"}
        base = demosaic_multiframe(burst, H, "RGGB", t_o=0.003, **d)
        # None and t_o_rb == t_o: the same projection on all channels
        torch.testing.assert_close(demosaic_multiframe(burst, H, "RGGB", t_o=0.003, t_o_rb=0.003, **d), base)
        # t_o_rb only changes red and blue
        out = demosaic_multiframe(burst, H, "RGGB", t_o=0.003, t_o_rb=0.01, n_iter=0, **d)
        ref = demosaic_multiframe(burst, H, "RGGB", t_o=0.003, n_iter=0, **d)
        torch.testing.assert_close(out[:, 1], ref[:, 1], atol=0, rtol=0)
        assert not torch.equal(out[:, 0::2], ref[:, 0::2])

    def test_reference_only_start_without_consistency(self, rng):
        # without the consistency set only the reference frame is demosaicked alone; the
        # other frames' single-frame estimates are not needed: same result for any ref
        rgb = torch.rand(1, 3, 12, 14, generator=rng, dtype=torch.float64)
        burst, H = make_bayer_burst(rgb, SHIFTS[:3], sigma=0.01, generator=rng)
        H1 = torch.linalg.inv(H[:, 1:2]) @ H  # frame 1 as the reference
        d = {"settings": "dissertation"}
        out = demosaic_multiframe(burst, H1, "RGGB", ref=1, consistency=False, n_iter=0, **d)
        single = demosaic(burst[:, 1], "RGGB", method="gevrekci2009", n_iter=0)
        assert out.shape == (1, 3, 12, 14) and torch.isfinite(out).all()
        # with no iteration the output is the observation projection of the reference's start
        torch.testing.assert_close(
            demosaic_multiframe(burst, H1, "RGGB", ref=1, consistency=False, n_iter=0, w_min=1e9, **d),
            single,
        )

    def test_exception(self, rng):
        rgb = torch.rand(1, 3, 8, 8, generator=rng)
        burst, H = make_bayer_burst(rgb, SHIFTS[:2], generator=rng)
        with pytest.raises(BurstError, match="at least 2 frames"):
            demosaic_multiframe(burst[:, :1], H[:, :1])
        with pytest.raises(ShapeError, match="H_ref_src must have N = 2"):
            demosaic_multiframe(burst, H[:, :1].expand(1, 3, 3, 3))
        with pytest.raises(BurstError, match="out of range"):
            demosaic_multiframe(burst, H, ref=5)
        with pytest.raises(ShapeError, match="burst must have shape"):
            demosaic_multiframe(burst[:, :, 0], H)
        with pytest.raises(ValueError, match="unknown CFA"):
            demosaic_multiframe(burst, H, "RBGG")
        with pytest.raises(ValueError, match="t_g and t_r must be >= 0"):
            demosaic_multiframe(burst, H, t_g=-0.1)
        with pytest.raises(ValueError, match="t_o and t_o_rb must be >= 0"):
            demosaic_multiframe(burst, H, t_o_rb=-0.1)
        with pytest.raises(ValueError, match="multi-frame settings"):
            demosaic_multiframe(burst, H, settings="thesis")
        with pytest.raises(ValueError, match="noise_sigma must be a finite number"):
            demosaic_multiframe(burst, H, noise_sigma=-0.01)

    def test_gradcheck(self, rng):
        rgb = torch.rand(1, 3, 6, 6, generator=rng, dtype=torch.float64)
        burst, H = make_bayer_burst(rgb, SHIFTS[:2], sigma=0.0)
        burst = burst.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(
            lambda b: demosaic_multiframe(b, H, "RGGB", settings="dissertation", n_iter=1),
            (burst,),
            eps=1e-7,
            atol=1e-5,
            fast_mode=True,
        )


def _smooth_rgb(size=48):
    x = 0.3 + 0.4 * torch.rand(1, 3, 3, 3, generator=torch.Generator().manual_seed(9))
    return torch.nn.functional.interpolate(x, size=(size, size), mode="bilinear", align_corners=True)


class TestNoiseAdaptedDefault:
    def test_estimated_sigma_on_a_synthetic_burst(self, data_dir):
        from srtorch.demosaic.multiframe import estimate_burst_noise_sigma

        rgb = _crop(data_dir, 64)  # bricks: a textured crop (a floor of ~0.005 without noise)
        for sigma in (0.01, 0.02):
            burst, H = make_bayer_burst(rgb, SHIFTS, sigma=sigma, generator=torch.Generator().manual_seed(2))
            est = estimate_burst_noise_sigma(burst, H, "RGGB")
            assert 0.9 * sigma < est < 1.4 * sigma, (sigma, est)
        burst, H = make_bayer_burst(rgb, SHIFTS, sigma=0.0)
        assert estimate_burst_noise_sigma(burst, H, "RGGB") < 0.007
        smooth = _smooth_rgb()
        burst, H = make_bayer_burst(smooth, SHIFTS, sigma=0.0)
        assert estimate_burst_noise_sigma(burst, H, "RGGB") < 0.001

    def test_settings_by_name_and_monotone(self):
        from srtorch.demosaic.multiframe import AUTO_MIN_SIGMA, DISSERTATION_SETTINGS, multiframe_settings

        d = multiframe_settings(settings="dissertation")
        assert {k: d[k] for k in DISSERTATION_SETTINGS} == DISSERTATION_SETTINGS
        assert d["t_d"] == pytest.approx(5 / 255) and d["consistency"] is True and d["n_iter"] == 3
        low = multiframe_settings(settings="auto", noise_sigma=0.5 * AUTO_MIN_SIGMA)
        assert low["settings"] == "dissertation" and low["noise_sigma"] == 0.5 * AUTO_MIN_SIGMA
        forced = multiframe_settings(settings="noise_adapted", noise_sigma=0.5 * AUTO_MIN_SIGMA)
        assert forced["settings"] == "noise_adapted" and forced["consistency"] is False
        grid = [AUTO_MIN_SIGMA * f for f in (1.0, 1.5, 2.0, 4.0, 8.0)]
        sets = [multiframe_settings(settings="auto", noise_sigma=s) for s in grid]
        assert all(s["settings"] == "noise_adapted" for s in sets)
        for key in ("t_g", "t_o_rb"):  # thresholds grow with the noise
            vals = [s[key] for s in sets]
            assert all(a < b for a, b in zip(vals, vals[1:])), (key, vals)
        with pytest.raises(ValueError, match="give noise_sigma"):
            multiframe_settings(settings="auto")

    def test_default_is_the_noise_adapted_setting_of_the_estimate(self, data_dir):
        from srtorch.demosaic.multiframe import estimate_burst_noise_sigma

        rgb = _crop(data_dir, 40)
        burst, H = make_bayer_burst(rgb, SHIFTS[:4], sigma=0.01, generator=torch.Generator().manual_seed(5))
        est = estimate_burst_noise_sigma(burst, H, "RGGB")
        want = demosaic_multiframe(burst, H, "RGGB", settings="dissertation", **noise_adapted_settings(est))
        torch.testing.assert_close(demosaic_multiframe(burst, H, "RGGB"), want, atol=0, rtol=0)
        # a given sigma (a raw noise profile) replaces the estimate; explicit options win
        given = demosaic_multiframe(burst, H, "RGGB", noise_sigma=0.02)
        torch.testing.assert_close(
            given, demosaic_multiframe(burst, H, "RGGB", **noise_adapted_settings(0.02))
        )
        two = demosaic_multiframe(burst, H, "RGGB", n_iter=2)
        want2 = demosaic_multiframe(burst, H, "RGGB", **{**noise_adapted_settings(est), "n_iter": 2})
        torch.testing.assert_close(two, want2, atol=0, rtol=0)

    def test_noise_free_burst_keeps_the_dissertation_parameters(self):
        burst, H = make_bayer_burst(_smooth_rgb(), SHIFTS[:4], sigma=0.0)
        torch.testing.assert_close(
            demosaic_multiframe(burst, H, "RGGB"),
            demosaic_multiframe(burst, H, "RGGB", settings="dissertation"),
        )


@pytest.mark.cuda
@pytest.mark.parametrize("noisy", [False, True])
def test_multiframe_cuda(rng, noisy):
    rgb = torch.rand(1, 3, 16, 18, generator=rng, dtype=torch.float64)
    burst, H = make_bayer_burst(rgb, SHIFTS[:4], generator=rng)
    opts = noise_adapted_settings(0.01) if noisy else {"settings": "dissertation"}
    ref = demosaic_multiframe(burst, H, "RGGB", **opts)
    out = demosaic_multiframe(burst.cuda(), H.cuda(), "RGGB", **opts)
    assert out.is_cuda
    torch.testing.assert_close(out.cpu(), ref, atol=1e-7, rtol=0)
