import pytest
import torch

from srtorch.core.checks import ShapeError
from srtorch.photometric import apply_lut, invert_lut, isotonic_regression, make_strictly_increasing


class TestApplyLut:
    def test_smoke_identity(self):
        lut = torch.linspace(0, 1, 256).expand(3, 256)
        x = torch.rand(2, 3, 5, 4)
        assert torch.allclose(apply_lut(x, lut), x, atol=1e-6)

    def test_batched_table(self):
        lut = torch.stack([torch.linspace(0, 1, 16).expand(2, 16), torch.linspace(0, 2, 16).expand(2, 16)])
        x = torch.full((2, 2, 1, 1), 0.5)
        assert apply_lut(x, lut).flatten().tolist() == pytest.approx([0.5, 0.5, 1.0, 1.0])

    def test_exception(self):
        with pytest.raises(ShapeError, match="channels"):
            apply_lut(torch.rand(1, 3, 2, 2), torch.rand(2, 256))

    def test_gradcheck(self):
        lut = torch.linspace(0, 1, 8, dtype=torch.float64).pow(2)[None].requires_grad_(True)
        x = torch.tensor([[[0.13, 0.61, 0.9]]], dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(apply_lut, (x, lut))


class TestInvertLut:
    def test_round_trip(self, rng):
        lut = make_strictly_increasing(torch.rand(3, 256, generator=rng).cumsum(-1))
        x = torch.rand(1, 3, 6, 7, generator=rng)
        y = apply_lut(x, lut)
        assert torch.allclose(invert_lut(y, lut), x, atol=1e-5)

    def test_out_of_range_clamps(self):
        lut = torch.linspace(1, 2, 10)[None]
        out = invert_lut(torch.tensor([[[0.0, 5.0]]]), lut)
        assert out.flatten().tolist() == [0.0, 1.0]

    def test_gradcheck(self):
        lut = torch.linspace(0, 1, 8, dtype=torch.float64).pow(2)[None]
        y = torch.tensor([[[0.05, 0.4, 0.8]]], dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda v: invert_lut(v, lut), (y,))


class TestMonotone:
    def test_strictly_increasing(self, rng):
        out = make_strictly_increasing(torch.randn(4, 50, generator=rng, dtype=torch.float64))
        assert bool((out.diff() > 0).all())

    def test_isotonic_properties(self, rng):
        y = torch.randn(3, 40, generator=rng).cumsum(-1) + torch.randn(3, 40, generator=rng) * 3
        w = torch.rand(3, 40, generator=rng)
        m = isotonic_regression(y, w)
        assert bool((m.diff() >= -1e-12).all())
        # weighted means are preserved by pooling
        assert torch.allclose((m * w).sum(-1), (y * w).sum(-1), rtol=1e-6, atol=1e-6)
        # already monotone input is returned unchanged
        s = torch.sort(y, -1).values
        assert torch.allclose(isotonic_regression(s, w), s)

    def test_isotonic_zero_weights_interpolated(self):
        m = isotonic_regression(torch.tensor([[0.0, 9.0, 2.0]]), torch.tensor([[1.0, 0.0, 1.0]]))
        assert m.tolist() == [[0.0, 1.0, 2.0]]
