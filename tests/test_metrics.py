import math

import pytest
import torch

from srtorch.core import ShapeError
from srtorch.metrics import corner_error, cpsnr, mse, psnr, repeatability, ssim


class TestPsnr:
    def test_known_value(self, rng):
        x = torch.rand(2, 3, 16, 16, generator=rng)
        y = x + 0.05
        assert torch.allclose(psnr(x, y), torch.full((2,), 10 * math.log10(1 / 0.0025)), atol=1e-4)

    def test_border_and_range(self):
        x = torch.zeros(1, 1, 10, 10)
        y = x.clone()
        y[..., 0, :] = 255  # only the border differs
        assert torch.isinf(psnr(x, y, data_range=255, border=1)).all()
        assert cpsnr(x, y, data_range=255)[0] < 20

    def test_exception(self):
        with pytest.raises(ShapeError, match="same shape"):
            mse(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 5))
        with pytest.raises(ValueError, match="leaves nothing"):
            psnr(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4), border=2)


def test_cpsnr_is_joint_mse():
    x = torch.zeros(1, 3, 8, 8)
    y = x.clone()
    y[:, 0] = 0.3  # only red differs: joint MSE = 0.09 / 3
    assert torch.allclose(cpsnr(x, y), torch.tensor([10 * math.log10(3 / 0.09)]), atol=1e-4)


def test_ssim_properties(rng):
    x = torch.rand(1, 1, 32, 32, generator=rng)
    assert torch.allclose(ssim(x, x), torch.ones(1))
    noisy = (x + 0.2 * torch.randn(x.shape, generator=rng)).clamp(0, 1)
    assert 0 < float(ssim(x, noisy)[0]) < 0.9


def test_ssim_small_image_error():
    with pytest.raises(ShapeError, match="at least 11x11"):
        ssim(torch.zeros(1, 3, 3, 3), torch.zeros(1, 3, 3, 3))
    assert ssim(torch.zeros(1, 1, 5, 5), torch.zeros(1, 1, 5, 5), window_size=5).shape == (1,)


def test_corner_error_translation_and_batch():
    H = torch.eye(3).repeat(4, 1, 1)
    T = H.clone()
    T[:, 0, 2] = torch.tensor([0.0, 1.0, 2.0, 3.0])
    T[:, 1, 2] = torch.tensor([0.0, 0.0, 0.0, 4.0])
    assert torch.allclose(corner_error(T, H, (5, 7)), torch.tensor([0.0, 1.0, 2.0, 5.0]))


class TestRepeatability:
    def test_identical_points(self, rng):
        p = torch.rand(50, 2, generator=rng) * 100
        r = repeatability(p, p.clone())
        assert r == {"rate": 1.0, "n_repeated": 50, "n_a": 50, "n_b": 50}

    def test_homography_and_region(self):
        a = torch.tensor([[5.0, 5.0], [50.0, 5.0], [90.0, 5.0]])
        H = torch.tensor([[1.0, 0, 20], [0, 1, 0], [0, 0, 1]])  # shift right by 20
        b = torch.tensor([[25.0, 5.5], [70.0, 7.0]])
        r = repeatability(a, b, H, size_b=(10, 100))
        # the third point of a maps to x=110, outside b: not counted
        assert r["n_a"] == 2 and r["n_repeated"] == 1 and r["rate"] == 0.5

    def test_mask(self):
        a = torch.tensor([[1.0, 1.0], [8.0, 8.0]])
        mask = torch.zeros(10, 10)
        mask[:5, :5] = 1
        r = repeatability(a, a.clone(), mask_a=mask, mask_b=mask)
        assert r["n_a"] == 1 and r["rate"] == 1.0

    def test_empty(self):
        r = repeatability(torch.zeros(0, 2), torch.ones(3, 2))
        assert r["rate"] == 0.0 and r["n_a"] == 0
