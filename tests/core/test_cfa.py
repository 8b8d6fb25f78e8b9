"""The CFA naming convention, tested against kornia and OpenCV."""

import cv2
import numpy as np
import pytest
import torch
from kornia.color import CFA, raw_to_rgb

from srtorch.core.cfa import CFA_PATTERNS, KORNIA_CFA, OPENCV_BAYER, cfa_channel_index, cfa_masks, check_cfa


def _colour_image(h=8, w=10):
    # distinct constant colours: R=0.2, G=0.5, B=0.8
    img = torch.empty(1, 3, h, w)
    img[:, 0], img[:, 1], img[:, 2] = 0.2, 0.5, 0.8
    return img


@pytest.mark.parametrize("pattern", CFA_PATTERNS)
def test_masks_follow_name(pattern):
    m = cfa_masks(pattern, (4, 6))
    letters = "RGB"
    for y in range(2):
        for x in range(2):
            c = int(m[:, y, x].argmax())
            assert letters[c] == pattern[2 * y + x]
    assert torch.equal(m.sum(0), torch.ones(4, 6))
    assert torch.equal(m[:, :2, :2], m[:, 2:4, 4:6])


@pytest.mark.parametrize("pattern", CFA_PATTERNS)
def test_kornia_mapping(pattern):
    # a constant-colour image mosaicked with our masks, demosaicked by kornia with the mapped
    # name, must come back with the same colour if (and only if) the names agree.
    img = _colour_image()
    mosaic = (cfa_masks(pattern, (8, 10)) * img).sum(1, keepdim=True)
    rgb = raw_to_rgb(mosaic, getattr(CFA, KORNIA_CFA[pattern]))
    inner = rgb[..., 2:-2, 2:-2]
    assert torch.allclose(inner, img[..., 2:-2, 2:-2], atol=1e-6)
    wrong = pattern.translate(str.maketrans("RB", "BR"))  # red and blue swapped
    rgb_wrong = raw_to_rgb(mosaic, getattr(CFA, KORNIA_CFA[wrong]))
    assert not torch.allclose(rgb_wrong[..., 2:-2, 2:-2], img[..., 2:-2, 2:-2], atol=1e-3)


@pytest.mark.parametrize("pattern", CFA_PATTERNS)
def test_opencv_mapping(pattern):
    img = _colour_image()
    mosaic = (cfa_masks(pattern, (8, 10)) * img).sum(1)[0]
    m8 = np.round(mosaic.numpy() * 255).astype(np.uint8)
    code = getattr(cv2, f"COLOR_Bayer{OPENCV_BAYER[pattern]}2RGB")
    rgb = cv2.cvtColor(m8, code)[2:-2, 2:-2].astype(float) / 255
    expect = np.array([0.2, 0.5, 0.8])
    assert np.abs(rgb - expect).max() < 2 / 255


def test_channel_index_and_errors():
    assert cfa_channel_index("BGGR") == ((2, 1), (1, 0))
    assert check_cfa("gbrg") == "GBRG"
    with pytest.raises(ValueError, match="unknown CFA pattern 'XTRANS'; choose one of"):
        check_cfa("XTRANS")
    with pytest.raises(TypeError, match="CFA pattern must be a string"):
        check_cfa(3)


def test_odd_sizes_and_dtype():
    m = cfa_masks("GRBG", (5, 7), dtype=torch.float64)
    assert m.shape == (3, 5, 7) and m.dtype == torch.float64
    assert torch.equal(m.sum(0), torch.ones(5, 7, dtype=torch.float64))
