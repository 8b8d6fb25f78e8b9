import pytest
import torch

from srtorch.photometric import (
    CameraResponse,
    certainty,
    certainty_crf_derivative,
    certainty_hat_Debevec1997,
    certainty_hat_Gevrekci2009,
    mapping_noise_weights,
)


class TestHatGevrekci:
    def test_breakpoints(self):
        z = torch.tensor([0.0, 15 / 255, 100 / 255, 240 / 255, 1.0, -0.1, 1.1])
        assert certainty_hat_Gevrekci2009(z).tolist() == pytest.approx([0, 1, 1, 1, 0, 0, 0], abs=1e-6)

    def test_linear_ramps(self):
        z = torch.tensor([7.5 / 255, 247.5 / 255])
        assert certainty_hat_Gevrekci2009(z).tolist() == pytest.approx([0.5, 0.5], abs=1e-5)

    def test_exception(self):
        with pytest.raises(ValueError, match="breakpoints"):
            certainty_hat_Gevrekci2009(torch.zeros(1), low=0.9, high=0.1)

    def test_dtype_device(self, device):
        z = torch.rand(5, dtype=torch.float64, device=device)
        w = certainty_hat_Gevrekci2009(z)
        assert w.dtype == torch.float64 and w.device == z.device


class TestHatDebevec:
    def test_shape(self):
        z = torch.linspace(0, 1, 255)
        w = certainty_hat_Debevec1997(z)
        assert torch.allclose(w, w.flip(0), atol=1e-6)  # symmetric
        assert float(w.max()) == pytest.approx(1.0, abs=1e-2) and float(w[0]) == 0 and float(w[-1]) == 0


class TestCrfDerivative:
    def test_gamma_camera(self):
        # g = z^gamma: d z / d ln E = z / gamma, i.e. linear in z (scaled to peak 1)
        crf = CameraResponse.gamma(2.2, channels=1)
        z = torch.tensor([[[0.2, 0.4, 0.8]]])
        w = certainty_crf_derivative(z, crf.inverse_lut)
        assert (w / z).flatten().tolist() == pytest.approx([1.0, 1.0, 1.0], rel=1e-2)
        assert certainty_crf_derivative(torch.tensor([[[1.0]]]), crf.inverse_lut).item() == 0.0

    def test_front_door(self):
        with pytest.raises(ValueError, match="inverse_lut"):
            certainty(torch.rand(3), "crf")
        with pytest.raises(ValueError, match="choose one of"):
            certainty(torch.rand(3), "nope")
        assert torch.equal(certainty(torch.rand(4), lambda z: z * 0), torch.zeros(4))


class TestMappingNoiseWeights:
    """Inverse noise variance of intensities pushed through a mapping table, relative to unmapped ones."""

    L = torch.linspace(0, 1, 256)

    def test_identity_is_one(self):
        z = torch.rand(2, 3, 5, 7, generator=torch.Generator().manual_seed(0))
        w = mapping_noise_weights(z, self.L.repeat(3, 1))
        assert torch.allclose(w, torch.ones_like(w), atol=1e-5)

    def test_inverse_squared_slope(self):
        z = torch.tensor([0.1, 0.2, 0.3]).view(1, 3, 1)
        up = (1.5 * self.L).clamp(max=1)[None]  # a darker frame mapped up: 1.5x the noise
        assert mapping_noise_weights(z, up).flatten().tolist() == pytest.approx([1 / 2.25] * 3, rel=1e-4)
        down = (0.6 * self.L)[None]  # a brighter frame mapped down: 0.6x the noise
        w = mapping_noise_weights(z, down)
        assert w.flatten().tolist() == pytest.approx([1 / 0.36] * 3, rel=1e-4)
        assert mapping_noise_weights(z, down, max_weight=1.0).flatten().tolist() == pytest.approx([1.0] * 3)

    def test_gamma_camera_quarter_exposure(self):
        """Frame at 1/4 of the reference's exposure through a gamma-2.2 response: z_ref = 4^(1/2.2) z."""
        k = 4 ** (1 / 2.2)
        z = torch.tensor([0.2, 0.3, 0.4]).view(1, 1, 3)
        w = mapping_noise_weights(z, (k * self.L).clamp(max=1)[None])
        assert w.flatten().tolist() == pytest.approx([1 / k**2] * 3, rel=1e-3)

    def test_flat_table_is_floored_not_infinite(self):
        z = torch.full((1, 1, 2), 0.5)
        flat = torch.full((1, 256), 0.7)  # where the reference saturates: no slope
        assert mapping_noise_weights(z, flat).flatten().tolist() == pytest.approx([4.0, 4.0])  # 1 / 0.5²
        assert mapping_noise_weights(z, flat, floor=0.25).flatten().tolist() == pytest.approx([16.0, 16.0])

    def test_smoothing_a_noisy_table(self):
        g = torch.Generator().manual_seed(0)
        lut = (2 * self.L + 0.004 * torch.rand(256, generator=g)).cummax(0).values.clamp(max=1)[None]
        z = torch.linspace(0.1, 0.4, 50).view(1, 1, 50)
        w9 = mapping_noise_weights(z, lut, smooth=9)
        w1 = mapping_noise_weights(z, lut, smooth=1)
        assert float((w9 - 0.25).abs().max()) < float((w1 - 0.25).abs().max())
        assert float((w9 - 0.25).abs().max()) < 0.03

    def test_bad_options(self):
        z, lut = torch.zeros(1, 1, 1), self.L[None]
        for kw in ({"smooth": 0}, {"smooth": 4}, {"smooth": 1.5}, {"max_weight": 0.0}, {"floor": 0.0}):
            with pytest.raises(ValueError):
                mapping_noise_weights(z, lut, **kw)

    def test_dtype_device(self, device):
        z = torch.rand(1, 1, 4, 4, dtype=torch.float64, device=device)
        w = mapping_noise_weights(z, (2 * self.L).clamp(max=1)[None].to(device))
        assert w.dtype == torch.float64 and w.device == z.device and w.shape == z.shape
