import pytest
import torch

from srtorch.core.checks import BurstError, ShapeError
from srtorch.photometric import (
    CameraResponse,
    estimate_crf,
    hdr_merge,
    predict_frame,
    simulate_exposures,
    tonemap_gamma,
    tonemap_reinhard,
)

from ._synth import TIMES, bracket


class TestMerge:
    @pytest.mark.parametrize("domain", ["log", "linear"])
    @pytest.mark.parametrize("weight", ["hat", "debevec", "crf", "debevec_crf"])
    def test_exact_camera_recovers_radiance(self, rng, domain, weight):
        crf = CameraResponse.gamma(2.2, channels=3, dtype=torch.float64)
        q, z = bracket(rng, crf, levels=None)
        q, z = q.double(), z.double()
        rad = hdr_merge(z, TIMES, crf, weight=weight, domain=domain)
        # every pixel is unsaturated in some frame: recovery is exact up to interpolation
        seen = ((z > 0.1) & (z < 0.9)).any(1)
        rel = ((rad - q).abs() / q)[seen]
        assert float(rel.max()) < 1e-2  # piecewise-linear table between the 256 knots

    def test_quantised_with_estimated_crf(self, rng):
        crf = CameraResponse.gamma(2.2, channels=3)
        q, z = bracket(rng, crf, noise=0.5 / 255)
        est = estimate_crf(z, TIMES, method="debevec", generator=rng)
        rad = hdr_merge(z, TIMES, est, weight="debevec_crf")
        ratio = rad / q
        s = ratio.median()  # the radiance is known up to the CRF's scale
        assert float(((ratio / s - 1).abs()).median()) < 0.02

    def test_order_independent(self, rng):
        crf = CameraResponse.gamma(2.2, channels=3)
        q, z = bracket(rng, crf)
        perm = torch.tensor([4, 2, 0, 3, 1])
        a = hdr_merge(z, TIMES, crf)
        b = hdr_merge(z[:, perm], torch.tensor(TIMES)[perm], crf)
        assert torch.allclose(a, b, rtol=1e-5)

    def test_never_nan(self):
        crf = CameraResponse.gamma(2.2, channels=1)
        z = torch.stack([torch.ones(1, 1, 2, 2), torch.zeros(1, 1, 2, 2)], 1)  # all saturated / all black
        z[0, 0, 0, 0, 0] = 1.0
        rad = hdr_merge(z, [1.0, 2.0], crf)
        assert bool(torch.isfinite(rad).all())

    def test_predict_frame_inverts_merge(self, rng):
        crf = CameraResponse.gamma(2.2, channels=3)
        q, z = bracket(rng, crf, levels=None)
        rad = hdr_merge(z, TIMES, crf, weight="debevec")
        zp = predict_frame(rad, TIMES[2], crf)
        ok = (z[:, 2] > 0.02) & (z[:, 2] < 0.98)
        assert float((zp - z[:, 2]).abs()[ok].max()) < 2e-3

    def test_exceptions(self, rng):
        crf = CameraResponse.gamma(2.2, channels=3)
        _, z = bracket(rng, crf)
        with pytest.raises(ShapeError, match="channels"):
            hdr_merge(z[:, :, :2], TIMES, crf)
        with pytest.raises(BurstError):
            hdr_merge(z[:, :1], TIMES[:1], crf)
        with pytest.raises(ValueError, match="merge domain"):
            hdr_merge(z, TIMES, crf, domain="sqrt")

    @pytest.mark.cuda
    def test_cuda(self, rng):
        crf = CameraResponse.gamma(2.2, channels=3).cuda()
        q, z = bracket(rng, CameraResponse.gamma(2.2, channels=3), levels=None)
        rad = hdr_merge(z.cuda(), TIMES, crf)
        assert rad.device.type == "cuda"
        seen = ((z > 0.1) & (z < 0.9)).any(1).cuda()
        assert float(((rad - q.cuda()).abs() / q.cuda())[seen].max()) < 5e-3


class TestTonemap:
    def test_gamma_range_and_order(self, rng):
        q = torch.exp(torch.randn(1, 3, 16, 16, generator=rng) * 3)
        out = tonemap_gamma(q, 0.5)
        assert float(out.min()) >= 0 and float(out.max()) <= 1
        # monotone in radiance (per channel)
        a = q[0, 0].flatten()
        b = out[0, 0].flatten()
        order = torch.argsort(a)
        assert bool((b[order].diff() >= -1e-7).all())

    def test_reinhard(self, rng):
        q = torch.exp(torch.randn(2, 3, 16, 16, generator=rng) * 3)
        out = tonemap_reinhard(q)
        assert out.shape == q.shape and float(out.max()) <= 1 and float(out.min()) >= 0
        # scale invariant: the log-average normalises exposure
        assert torch.allclose(tonemap_reinhard(q * 100), out, atol=1e-3)

    def test_exception(self):
        with pytest.raises(ValueError, match="NaN"):
            tonemap_gamma(torch.full((1, 3, 2, 2), float("nan")))
        with pytest.raises(ShapeError):
            tonemap_reinhard(torch.rand(3, 2, 2))


def test_simulate_is_consistent(rng):
    crf = CameraResponse.gamma(2.2, channels=3)
    q = torch.rand(1, 3, 4, 4, generator=rng)
    z = simulate_exposures(q, [1.0], crf, levels=None)
    assert torch.allclose(z[:, 0], (q.clamp(0, 1)) ** (1 / 2.2), atol=1e-4)
