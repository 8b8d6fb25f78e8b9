"""Noise-model merge weight, leave-one-exposure-out score, sampling, and the real-bracket fixes."""

import pytest
import torch

from srtorch.photometric import (
    CameraResponse,
    crf_Debevec1997,
    crf_EMoR2004,
    crf_Mitsunaga1999,
    crf_rmse_levels,
    hdr_merge,
    leave_one_exposure_out,
    level_log_variance,
    response_log_variance,
    simulate_exposures,
)
from srtorch.photometric._common import sample_pixels

from ._synth import TIMES, bracket


@pytest.fixture(scope="module")
def noisy():
    g = torch.Generator().manual_seed(7)
    crf = CameraResponse.gamma(2.2, channels=3)
    q, z = bracket(g, crf, noise=2 / 255, size=(64, 64))
    return crf, q, z


class TestNoiseModel:
    def test_variance_follows_the_response_slope(self, noisy):
        crf, _, z = noisy
        var = response_log_variance(z, TIMES, crf, generator=torch.Generator().manual_seed(0))
        assert var.shape == (3, 256) and bool(torch.isinf(var[:, [0, -1]]).all())
        # constant noise on z, g = z^2.2: var(ln g) ~ (2.2 sigma / z)^2 falls with z
        assert bool((var[:, 40] > 3 * var[:, 160]).all())

    def test_loo_residual_is_not_the_in_sample_one(self):
        # two frames of equal noise: the leave-one-out residual holds both frames' variance
        P = 500
        g = torch.Generator().manual_seed(0)
        lt = torch.zeros(P, 2)
        lg = torch.log(torch.linspace(0, 1, 256).clamp_min(1e-3))[None]
        z = (0.5 + 0.01 * torch.randn(P, 2, 1, generator=g)).clamp(0, 1)
        ok = torch.ones_like(z, dtype=torch.bool)
        args = (z, ok, lt, lg, torch.ones_like(z))
        tot, n = level_log_variance(*args, smooth=128, prior_count=0, deconvolve=False)
        own, _ = level_log_variance(*args, smooth=128, prior_count=0)
        d = torch.log(z[:, 0, 0]) - torch.log(z[:, 1, 0])
        assert float(tot[0, 128]) == pytest.approx(float(d.pow(2).mean()), rel=0.05)
        # the other frame's share removed: the variance of one observation, (0.01 / 0.5)^2
        assert float(own[0, 128]) == pytest.approx(0.5 * float(tot[0, 128]), rel=0.05)
        assert float(own[0, 128]) == pytest.approx(4e-4, rel=0.15)
        assert float(n.sum()) == 2 * P

    def test_noise_weight_beats_uniform(self, noisy):
        crf, q, z = noisy
        err = {}
        for w in ("noise", "uniform", "debevec"):
            rad = hdr_merge(z, TIMES, crf, weight=w)
            seen = ((z > 0.05) & (z < 0.95)).any(1)
            err[w] = float((torch.log(rad) - torch.log(q))[seen].pow(2).mean())
        assert err["noise"] < err["uniform"] and err["noise"] < 1.05 * err["debevec"]

    def test_debevec_provides_the_variance_and_scaled_keeps_it(self, noisy):
        _, _, z = noisy
        crf = crf_Debevec1997(z, TIMES, reweight=1, generator=torch.Generator().manual_seed(0))
        assert crf.log_variance.shape == (3, 256)
        assert crf.scaled(3.0).log_variance is crf.log_variance
        rad = hdr_merge(z, TIMES, crf, weight="noise")
        assert bool(torch.isfinite(rad).all()) and bool((rad > 0).all())

    def test_grid_fast_path_equals_interpolation(self, noisy):
        crf, _, z = noisy
        a = hdr_merge(z, TIMES, crf, weight="debevec_crf")
        b = hdr_merge(z + 1e-2 / 255, TIMES, crf, weight="debevec_crf")  # off the grid: interpolated
        assert torch.allclose(a, b, rtol=2e-2)

    def test_unknown_weight(self, noisy):
        crf, _, z = noisy
        with pytest.raises(ValueError, match="choose one of"):
            hdr_merge(z, TIMES, crf, weight="gauss")


class TestLeaveOneOut:
    def test_true_response_scores_best(self, noisy):
        crf, _, z = noisy
        good = leave_one_exposure_out(z[0], TIMES, crf, frames=[1, 2, 3])
        bad = leave_one_exposure_out(z[0], TIMES, CameraResponse.gamma(1.6, channels=3), frames=[1, 2, 3])
        assert good.shape == (3,) and bool((good < bad).all()) and float(good.max()) < 8.0

    def test_stride_and_shape_check(self, noisy):
        crf, _, z = noisy
        s = leave_one_exposure_out(z[0], TIMES, crf, frames=[2], stride=2)
        assert bool(torch.isfinite(s).all())
        with pytest.raises(Exception, match="burst"):
            leave_one_exposure_out(z, TIMES, crf)

    def test_nan_outside_the_stride_is_still_refused(self, noisy):
        crf, _, z = noisy
        bad = z[0].clone()
        bad[1, 0, 1, 1] = float("nan")  # a pixel stride 2 does not evaluate
        with pytest.raises(ValueError, match="burst holds 1 NaN"):
            leave_one_exposure_out(bad, TIMES, crf, frames=[2], stride=2)


class TestSampling:
    def test_stack_strata_reach_pixels_saturated_in_the_median_frame(self, noisy):
        _, _, z = noisy
        g = torch.Generator().manual_seed(0)
        zr, _, _ = sample_pixels(z, None, 512, g, stratify_by="reference")
        zs, _, _ = sample_pixels(z, None, 512, g, stratify_by="stack")
        mid = len(TIMES) // 2
        sat_r = float((zr[:, mid] >= 1).float().mean())
        sat_s = float((zs[:, mid] >= 1).float().mean())
        assert zs.shape == (512, len(TIMES), 3) and sat_s > sat_r

    def test_smooth_fraction_avoids_edges(self):
        z = torch.zeros(1, 2, 1, 32, 32)
        z[..., 16:] = 0.8  # one vertical edge
        z[:, 1] = z[:, 1] * 0.5 + 0.1
        g = torch.Generator().manual_seed(0)
        zz, _, _ = sample_pixels(z, None, 64, g, smooth_fraction=0.5, stratify=False)
        assert zz.shape[0] == 64
        with pytest.raises(ValueError, match="smooth_fraction"):
            sample_pixels(z, None, 64, g, smooth_fraction=0.0)
        with pytest.raises(ValueError, match="stratify_by"):
            sample_pixels(z, None, 64, g, stratify_by="median")


def _memorial(data_dir, step=4):
    from srtorch.io import read_image

    root = data_dir / "hdr_memorial"
    rows = [
        ln.split()
        for ln in (root / "image_list.txt").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    ]
    fr = torch.stack([read_image(root / r[0]) for r in rows])[..., ::step, ::step]
    t = torch.tensor([float(r[1]) for r in rows])
    blue = (fr[:, 0] == 0) & (fr[:, 1] == 0) & (fr[:, 2] == 1)
    return fr, t, ~blue[:, None]


class TestMemorial:
    """Regressions of the failures on the real bracket (issue 5): flat tables and degenerate fits."""

    def test_fits_are_not_degenerate(self, data_dir):
        fr, t, v = _memorial(data_dir)
        gen = torch.Generator
        deb = crf_Debevec1997(fr, t, smoothness=10.0, valid=v, generator=gen().manual_seed(0))
        # old failure: an up-curving extrapolation below the film's black floor made the
        # running-maximum table flat up to mid-grey (green)
        assert bool((deb.inverse_lut[:, 128] / deb.inverse_lut[:, 64] > 2.5).all())
        emor = crf_EMoR2004(fr, t, valid=v, generator=gen().manual_seed(0))
        assert crf_rmse_levels(emor, deb, low=20 / 255) < 5.0
        # Mitsunaga-Nayar: the paper's g(1) = 1 normalisation falls into the degenerate minimum
        paper = crf_Mitsunaga1999(fr, t, pin=1.0, min_rise=0.0, valid=v, generator=gen().manual_seed(0))
        fixed = crf_Mitsunaga1999(fr, t, valid=v, generator=gen().manual_seed(0))
        assert bool((fixed.inverse_lut[:, 128] / fixed.inverse_lut[:, 64] > 2.5).all())
        assert crf_rmse_levels(fixed, deb, low=20 / 255) < 0.6 * crf_rmse_levels(paper, deb, low=20 / 255)

    def test_proximity_improves_the_prediction(self, data_dir):
        # session 3: predicting a middle frame from the frames exposed like it (2-stop Gaussian)
        # beats the plain merge (benchmark: 0.844x -> 0.66x OpenCV); here on a 4x subsample
        fr, t, v = _memorial(data_dir)
        keep = [i for i in range(len(t)) if i != 5]
        crf = crf_Debevec1997(fr[keep], t[keep], valid=v[keep], generator=torch.Generator().manual_seed(0))
        kw = {"weight": "noise", "valid": v, "frames": [4, 6, 8, 10]}
        plain = leave_one_exposure_out(fr, t, crf, **kw)
        near = leave_one_exposure_out(fr, t, crf, proximity=2.0, **kw)
        assert bool(torch.isfinite(near).all()) and float(near.mean()) < 0.95 * float(plain.mean())


@pytest.mark.cuda
def test_noise_merge_cuda(noisy):
    crf, q, z = noisy
    d = crf_Debevec1997(z.cuda(), TIMES, reweight=1, generator=torch.Generator().manual_seed(0))
    rad = hdr_merge(z.cuda(), TIMES, d, weight="noise")
    assert rad.device.type == "cuda" and bool(torch.isfinite(rad).all())
    s = leave_one_exposure_out(z[0].cuda(), TIMES, d, weight="noise", frames=[2])
    assert float(s) < 5.0


def test_simulated_round_trip_with_noise_weight():
    crf = CameraResponse.gamma(2.0, channels=1)
    q = torch.full((1, 1, 4, 4), 0.3)
    z = simulate_exposures(q, [0.5, 1.0, 2.0], crf)
    rad = hdr_merge(z, [0.5, 1.0, 2.0], crf, weight="noise")
    assert torch.allclose(rad, q, rtol=0.05)


class TestExposureProximity:
    """Frame weights favouring the exposures near the predicted one (session 3, issue 5)."""

    def test_values_and_checks(self):
        from srtorch.photometric import exposure_proximity

        p = exposure_proximity([0.25, 1.0, 4.0, 2.0], 1.0, width=1.0)
        assert p.tolist() == pytest.approx(
            [float(torch.exp(torch.tensor(-2.0))), 1.0, 0.1353352832, 0.6065306597]
        )
        assert exposure_proximity(torch.tensor([[1.0, 8.0]]), torch.tensor([8.0]), 3.0).shape == (1, 2)
        assert exposure_proximity([1.0, 1000.0], 1.0, float("inf")).tolist() == [1.0, 1.0]
        with pytest.raises(ValueError, match="width"):
            exposure_proximity([1.0, 2.0], 1.0, 0.0)
        with pytest.raises(ValueError, match="> 0"):
            exposure_proximity([1.0, -2.0], 1.0, 1.0)

    def test_frame_weights_in_the_merge(self, noisy):
        crf, _, z = noisy
        base = hdr_merge(z, TIMES, crf, weight="debevec")
        assert torch.equal(hdr_merge(z, TIMES, crf, weight="debevec", frame_weights=[1.0] * len(TIMES)), base)
        # a zero weight drops the frame wherever another frame is usable
        drop = hdr_merge(z[:, 1:], TIMES[1:], crf, weight="debevec")
        zero = hdr_merge(z, TIMES, crf, weight="debevec", frame_weights=[0.0] + [1.0] * (len(TIMES) - 1))
        usable = ((z[:, 1:] > 0) & (z[:, 1:] < 1)).any(1)
        assert torch.allclose(zero[usable], drop[usable], rtol=1e-5)
        with pytest.raises(Exception, match="frame_weights"):
            hdr_merge(z, TIMES, crf, frame_weights=[1.0, 1.0])
        with pytest.raises(ValueError, match="frame_weights"):
            hdr_merge(z, TIMES, crf, frame_weights=[-1.0] + [1.0] * (len(TIMES) - 1))

    def test_proximity_tolerates_a_wrong_response(self, noisy):
        # the bracket was shot with gamma 2.2; a 1.8 model misplaces the radiance the far
        # frames give: predicting an inner frame from its neighbours cancels more of that error
        _, _, z = noisy
        wrong = CameraResponse.gamma(1.8, channels=3)
        plain = leave_one_exposure_out(z[0], TIMES, wrong, weight="debevec", frames=[2, 3])
        near = leave_one_exposure_out(z[0], TIMES, wrong, weight="debevec", frames=[2, 3], proximity=1.0)
        assert bool((near < plain).all())
        # with the true response both are small
        crf = CameraResponse.gamma(2.2, channels=3)
        assert float(leave_one_exposure_out(z[0], TIMES, crf, frames=[2], proximity=1.0)) < 5.0


@pytest.mark.cuda
def test_proximity_merge_cuda(noisy):
    from srtorch.photometric import exposure_proximity

    crf, _, z = noisy
    t = torch.tensor(TIMES)
    fw = exposure_proximity(t, 1.0, 1.0)
    a = hdr_merge(z.cuda(), t.cuda(), crf.cuda(), weight="debevec_crf", frame_weights=fw.cuda())
    b = hdr_merge(z, t, crf, weight="debevec_crf", frame_weights=fw)
    assert a.device.type == "cuda" and torch.allclose(a.cpu(), b, rtol=1e-4)
    s = leave_one_exposure_out(z[0].cuda(), TIMES, crf.cuda(), frames=[2], proximity=1.0)
    assert float(s) < 5.0
