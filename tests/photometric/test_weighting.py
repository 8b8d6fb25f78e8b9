import pytest
import torch

from srtorch.photometric import (
    CameraResponse,
    certainty,
    certainty_crf_derivative,
    certainty_hat_Debevec1997,
    certainty_hat_Gevrekci2009,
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
