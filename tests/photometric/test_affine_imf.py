import pytest
import torch

from srtorch.core.checks import ShapeError
from srtorch.photometric import (
    CameraResponse,
    affine_photometric_apply,
    affine_photometric_fit,
    apply_imf,
    comparagram,
    imf_from_comparagram,
    imf_from_crf,
    imf_from_histograms,
)

from ._synth import radiance_map


class TestAffine:
    def test_recovers_gain_offset(self, rng):
        src = torch.rand(2, 3, 16, 12, generator=rng) * 0.6 + 0.1
        a = torch.tensor([[1.2, 0.8, 1.0], [0.5, 1.5, 1.1]])
        b = torch.tensor([[0.05, -0.02, 0.0], [0.1, 0.0, -0.05]])
        dst = affine_photometric_apply(src, a, b)
        a2, b2 = affine_photometric_fit(src, dst, mask=torch.ones_like(src, dtype=torch.bool))
        assert torch.allclose(a2, a, atol=1e-4) and torch.allclose(b2, b, atol=1e-4)

    def test_exception(self):
        with pytest.raises(ShapeError):
            affine_photometric_fit(torch.rand(1, 3, 4, 4), torch.rand(1, 3, 4, 5))
        with pytest.raises(ValueError, match="usable"):
            affine_photometric_fit(torch.ones(1, 1, 4, 4), torch.ones(1, 1, 4, 4))
        with pytest.raises(ValueError, match="NaN"):
            affine_photometric_fit(torch.full((1, 1, 2, 2), float("nan")), torch.rand(1, 1, 2, 2))


def _pair(rng, crf, ratio):
    q = radiance_map(rng, (64, 64), crf.channels, span=6.0)
    t = torch.tensor([1.0, ratio]) * 0.5
    from srtorch.photometric import simulate_exposures

    z = simulate_exposures(q, t, crf)
    return z[:, 0], z[:, 1]


class TestIMF:
    @pytest.mark.parametrize("ratio", [2.0, 4.0, 8.0])
    def test_comparagram_recovers_known_imf(self, rng, ratio):
        crf = CameraResponse.gamma(2.2, channels=3)
        src, dst = _pair(rng, crf, ratio)
        lut = imf_from_comparagram(src, dst)
        true = imf_from_crf(crf, ratio)
        assert bool((lut.diff() >= 0).all())
        # compare on levels that occur in the source and are not saturated in the destination
        seen = comparagram(src, dst).sum(-1)[0] > 20
        ok = seen & (true < 0.97)
        err = (lut[0] - true)[ok].abs().max()
        assert float(err) < 2.5 / 255

    def test_histogram_specification(self, rng):
        crf = CameraResponse.gamma(2.2, channels=3)
        src, dst = _pair(rng, crf, 4.0)
        lut = imf_from_histograms(src, dst)
        true = imf_from_crf(crf, 4.0)
        seen = comparagram(src, dst).sum(-1)[0] > 20
        ok = seen & (true < 0.97)
        assert bool((lut.diff() >= 0).all())
        assert float((lut[0] - true)[ok].abs().max()) < 3.5 / 255

    def test_apply_is_differentiable(self):
        lut = torch.linspace(0, 1, 256).pow(0.5)[None, None].requires_grad_(True)
        z = torch.full((1, 1, 2, 2), 0.3, requires_grad=True)
        apply_imf(z, lut).sum().backward()
        assert z.grad is not None and lut.grad is not None and float(z.grad.abs().sum()) > 0

    def test_imf_from_crf_identity(self):
        crf = CameraResponse.gamma(2.2, channels=2)
        assert torch.allclose(imf_from_crf(crf, 1.0), torch.linspace(0, 1, 256).expand(2, 256), atol=1e-4)

    def test_exception(self):
        with pytest.raises(ShapeError):
            imf_from_comparagram(torch.rand(1, 3, 4, 4), torch.rand(1, 2, 4, 4))
