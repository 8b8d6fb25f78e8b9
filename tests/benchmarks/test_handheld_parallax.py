"""The parallax bursts of ``benchmarks/handheld.py`` (two depth layers, issue 15): shapes, layer mask,
ground truth, determinism, and that the generator uses no srtorch operator."""

from __future__ import annotations

import ast
import inspect

import cv2
import numpy as np

from benchmarks import handheld, handheld_align


def _photo(n: int = 96, seed: int = 0) -> np.ndarray:
    """A photo-like uint8 RGB image (multi-scale texture)."""
    g = np.random.default_rng(seed)
    x = sum(
        a * cv2.GaussianBlur(g.random((n, n + 16, 3)), (0, 0), s) * s for s, a in ((0.7, 0.4), (2.0, 0.5))
    )
    x = (x - x.min()) / (x.max() - x.min())
    return (x * 255).round().astype(np.uint8)


def _burst(seed: int = 3, n: int = 4, F: int = 2, **kw):
    return handheld.make_parallax_burst(
        _photo(seed=0), _photo(seed=1), F, n, np.random.default_rng(seed), **kw
    )


def test_shapes_and_layer_mask():
    gt, frames, Hs, near = _burst()
    assert gt.shape == (96, 112, 3) and near.shape == (96, 112)
    assert len(frames) == len(Hs) == 4 and all(f.shape == (48, 56, 3) for f in frames)
    assert gt.min() >= 0 and gt.max() <= 1 and all(0 <= f.min() and f.max() <= 1 for f in frames)
    assert set(np.unique(near)) == {0.0, 1.0}
    # the near layer lies below a tilted line through 55-70 % of the height: top rows far, bottom rows near
    assert near[:40].max() == 0 and near[-20:].min() == 1
    np.testing.assert_array_equal(Hs[0], np.eye(3))
    for H in Hs[1:]:  # the far layer's hand shake: small affine maps
        assert np.allclose(H[2], [0, 0, 1]) and np.abs(H[:2, 2]).max() < 5


def test_ground_truth_is_the_reference_scene():
    # the layers' textures on the HR grid, and frame 0 is that scene through the optics and the sensor
    gt, frames, _, near = _burst(noise=0.0, psf=0.0)
    a = _photo(seed=0)[:96, :112] / 255.0
    b = cv2.resize(_photo(seed=1), (112, 96)) / 255.0
    np.testing.assert_allclose(gt[near == 0], a[near == 0], atol=1e-5)
    np.testing.assert_allclose(gt[near == 1], b[near == 1], atol=1e-5)
    lr = cv2.resize(gt, (56, 48), interpolation=cv2.INTER_AREA)
    assert np.abs(lr - frames[0]).max() <= 0.5 / 255 + 1e-4  # 8-bit quantisation only


def test_deterministic_seed():
    a, b, c = _burst(seed=5), _burst(seed=5), _burst(seed=6)
    for x, y in zip(a[1], b[1]):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a[3], b[3])
    assert any(not np.array_equal(x, y) for x, y in zip(a[1], c[1]))


def test_far_layer_maps_register_the_far_layer():
    # shift-and-add by the far layer's maps (no noise, no blur): the far layer better than the near one
    gt, frames, Hs, near = _burst(noise=0.0, psf=0.0, n=3)
    sa = handheld.shift_add(frames, Hs, 2)
    far_err = handheld.psnr(sa, gt, 8, 1 - near)
    near_err = handheld.psnr(sa, gt, 8, near)
    assert far_err > near_err


def test_generators_use_no_srtorch():
    for mod in (handheld_align,):
        src = inspect.getsource(mod.make_burst)
        tree = ast.parse(src)
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert not [m for m in names if m.split(".")[0] == "srtorch"]
    src = inspect.getsource(handheld.make_parallax_burst)
    assert "srtorch" not in src
