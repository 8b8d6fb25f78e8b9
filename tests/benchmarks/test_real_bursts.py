"""The real-bursts benchmark's instrument: the independent forward model and its protocol check.

The forward model and the generator (``benchmarks/independent.py``) must not use srtorch; the
leave-one-frame-out protocol must rank a burst's ground truth first, srtorch told the true PSF
(on the standard grid) second, shift-and-add third and bicubic last (issue 14, item 5).
"""

from __future__ import annotations

import ast
import inspect

import cv2
import numpy as np
import pytest

from benchmarks import independent as ind
from benchmarks import real_bursts as rb


def _photo(n: int = 200, seed: int = 0) -> np.ndarray:
    """A photo-like uint8 RGB test image: multi-scale texture and a few sharp-edged shapes."""
    g = np.random.default_rng(seed)
    x = np.zeros((n, n, 3))
    for s, a in ((0.7, 0.4), (1.5, 0.4), (4.0, 0.5)):
        x += a * cv2.GaussianBlur(g.random((n, n, 3)), (0, 0), s) * s
    x = (x - x.min()) / (x.max() - x.min())
    for _ in range(6):
        c = tuple(int(v) for v in g.integers(20, n - 20, 2))
        cv2.circle(x, c, int(g.integers(5, 20)), tuple(float(v) for v in g.random(3)), -1)
    return (np.clip(x, 0, 1) * 255).round().astype(np.uint8)


class TestIndependence:
    def test_no_srtorch_import(self):
        tree = ast.parse(inspect.getsource(ind))
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert names and not [m for m in names if m.split(".")[0] == "srtorch"]


class TestForwardModel:
    def test_grid_matches_cv2_resize(self):
        lr = np.tile(np.arange(6.0), (6, 1)) * 10  # a ramp: every interpolator reproduces it
        up = cv2.resize(lr, (18, 18), interpolation=cv2.INTER_LINEAR)
        hx = ind.lr_to_hr(3) @ np.array([2.0, 0.0, 1.0])  # LR pixel 2 -> HR coordinate 7
        assert hx[0] == 7.0 and up[5, 7] == pytest.approx(lr[0, 2])

    def test_predicts_noise_free_frames(self):
        b = ind.make_burst(_photo(), 2, 4, np.random.default_rng(1), crop=128, noise=0.0, psf_sigma_lr=0.6)
        for j in range(4):
            pred = ind.predict_frame(b.gt, b.H_ref_src[j], 2, 0.6, b.frames[j].shape[:2])
            mask = ind.valid_mask(b.H_ref_src[j], pred.shape[:2], pred.shape[:2])
            # only the 8-bit rounding and the order of blur and warp separate the two
            assert ind.psnr_masked(pred, b.frames[j], mask) > 45

    def test_reference_frame_is_area_sampled(self):
        img = _photo()
        b = ind.make_burst(img, 2, 1, np.random.default_rng(0), crop=128, noise=0.0, psf_sigma_lr=0.0)
        area = cv2.resize(b.gt, (64, 64), interpolation=cv2.INTER_AREA)
        assert np.abs(area - b.frames[0]).max() <= 0.5 + 1e-9

    def test_valid_mask_excludes_unseen_pixels(self):
        H = np.eye(3)
        H[1, 2] = -5.0  # frame row y sees reference row y - 5
        m = ind.valid_mask(H, (20, 20), (20, 20), border=0, margin=0)
        assert not m[:5].any() and m[5:].all()

    def test_shift_and_add_of_identical_frames_is_bicubic(self):
        f = _photo(64)[..., 0]
        sa = ind.shift_and_add([f, f], [np.eye(3)] * 2, 2, f.shape)
        np.testing.assert_allclose(sa, rb.bicubic(f, 2), atol=1e-9)

    def test_exception_crop(self):
        with pytest.raises(ValueError, match="multiple of 2"):
            ind.make_burst(_photo(64), 2, 2, np.random.default_rng(0), crop=33)


class TestEccRegistration:
    def test_recovers_homographies(self):
        b = ind.make_burst(_photo(), 2, 3, np.random.default_rng(3), crop=128, noise=0.005)
        H = rb.register_ecc(b.frames)
        assert np.allclose(H[0], np.eye(3))
        err = rb.corner_error(H[1:], b.H_ref_src[1:], b.frames[0].shape[:2])
        assert err < 0.35  # 8 parameters from two 64 px aliased frames: 0.21 px at the worst corner


class TestProtocol:
    def test_heldout_spread(self):
        assert rb.heldout_indices(9, 3) == [1, 4, 8]
        assert rb.heldout_indices(7, 3) == [1, 4, 6]

    def test_summarise_picks_one_sigma_per_method(self):
        s = rb.summarise({"a": [[1.0, 3.0], [2.0, 1.0]]}, (0.0, 0.5))
        assert s["a"]["sigma_lr"] == 0.5 and s["a"]["psnr_db"] == 2.0
        assert s["a"]["psnr_db_sigma_per_frame"] == 2.5
        assert "psnr_db_default_grid" not in s["a"]  # the default grid: nothing beside

    def test_summarise_fine_grid_reports_the_default_grid_beside(self):
        sig = rb.sigma_grid(0.125)  # 0, 0.125 … 1: the default grid every second value
        row = [float(i == 3) for i in range(len(sig))]  # peak at 0.375, off the default grid
        row[2] = 0.5  # 0.25: the default grid's best
        s = rb.summarise({"a": [row, row]}, sig)
        assert s["a"]["sigma_lr"] == 0.375 and s["a"]["psnr_db"] == 1.0
        assert s["a"]["sigma_lr_default_grid"] == 0.25 and s["a"]["psnr_db_default_grid"] == 0.5

    def test_validation_ranking(self):
        """Truth > srtorch with the true PSF (standard grid) > shift-and-add > bicubic."""
        r = rb.validate_protocol(_photo(), 2, frames=7, heldout=3, crop=128, seed=0, log=lambda m: None)
        s = {k: v["psnr_db"] for k, v in r["methods"].items()}
        assert r["ranking_ok"], s
        # the truth predicts the frames to the noise floor (noise 0.01 -> 40 dB), within registration error
        assert 38.0 < s["truth"] < 40.5
        # and it is the ground truth: the scorer's ground-truth PSNR of the truth is perfect
        assert r["gt_psnr_db"]["truth"] > 100
        # a grid offset is absorbed as a translation, and reported: srtorch's offset grid (if any)
        # costs well under the margins above once folded into the forward model
        t_raw = np.asarray(r["methods"]["srtorch_true_psf"]["translation_lr_px"])
        t_std = np.asarray(r["methods"]["srtorch_true_psf_std_grid"]["translation_lr_px"])
        offset = r["srtorch_grid_shift_hr_px"] / 2  # LR px
        np.testing.assert_allclose(t_raw - t_std, [-offset, -offset], atol=0.05)
        assert s["srtorch_true_psf"] > s["srtorch_true_psf_std_grid"] - 0.6

    def test_lr_alignment_is_the_tools_way(self):
        """Without refolding, the scorer resamples the LR prediction by ECC's shift (real_burst_loo.py)."""
        b = ind.make_burst(_photo(), 2, 3, np.random.default_rng(2), crop=96, noise=0.0, psf_sigma_lr=0.5)
        real = b.frames[1].astype(float)
        mask = ind.valid_mask(b.H_ref_src[1], real.shape[:2], real.shape[:2])
        p_fold, t_fold = ind.score_prediction(b.gt, b.H_ref_src[1], 2, real, mask, (0.5,))
        p_lr, _ = ind.score_prediction(b.gt, b.H_ref_src[1], 2, real, mask, (0.5,), refold=False)
        assert p_fold[0] >= p_lr[0] - 0.05 and np.abs(t_fold[0]).max() < 0.05
