"""Kernel-regression merge (Wronski et al. 2019): ground-truth and property tests."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from srtorch.core.checks import BurstError, ShapeError
from srtorch.solvers.wronski2019 import (
    DEFAULT_KERNEL,
    HandheldMerge,
    flow_from_homographies,
    kernel_covariance_Wronski2019,
    merge_Wronski2019,
    robustness_Wronski2019,
)


def _eye(n, dtype=torch.float32):
    return torch.eye(3, dtype=dtype).repeat(n, 1, 1)


def _texture(h, w, g, dtype=torch.float32, channels=3, div=4.0):
    """Random texture (bicubic upsampling of noise by ``div``), on [0, 1]."""
    base = torch.rand(1, channels, int(h // div) + 3, int(w // div) + 3, generator=g, dtype=dtype)
    up = F.interpolate(base, size=(h + 12, w + 12), mode="bicubic", align_corners=False)
    return up[0, :, 6 : 6 + h, 6 : 6 + w].clamp(0, 1)


def _shifted_burst(hr, F_, shifts):
    """Frames by area sampling of the HR image moved by integer HR shifts ``(dx, dy)``.

    Frame k's HR pixel ``x`` shows ``hr(x + d_k)``, so its LR pixel ``q`` (centre HR ``F q + (F-1)/2 + d``)
    shows the reference LR point ``q + d / F``: ``H_ref_src`` = translation by ``d / F``.
    """
    C, Hh, Wh = hr.shape
    m = max(max(abs(dx), abs(dy)) for dx, dy in shifts)
    frames, Hs = [], []
    for dx, dy in shifts:
        crop = hr[:, m + dy : Hh - m + dy, m + dx : Wh - m + dx]
        frames.append(F.avg_pool2d(crop[None], F_)[0])
        H = torch.eye(3)
        H[0, 2], H[1, 2] = dx / F_, dy / F_
        Hs.append(H)
    return torch.stack(frames), torch.stack(Hs), hr[:, m : Hh - m, m : Wh - m]


class TestFlowFromHomographies:
    def test_translation_and_identity(self):
        H = _eye(3)
        H[1, 0, 2], H[2, 1, 2] = 0.25, -0.75
        f = flow_from_homographies(H, (5, 7))
        assert f.shape == (3, 2, 5, 7)
        assert torch.all(f[0] == 0)
        torch.testing.assert_close(f[1, 0], torch.full((5, 7), -0.25))
        torch.testing.assert_close(f[2, 1], torch.full((5, 7), 0.75))

    def test_flow_equals_homography_input(self):
        g = torch.Generator().manual_seed(0)
        frames = _texture(16, 20, g)[None].repeat(3, 1, 1, 1)
        H = _eye(3)
        H[1, 0, 2] = 0.4
        H[2, 0, 1] = 0.01
        a = merge_Wronski2019(frames, 2, H_ref_src=H).image
        b = merge_Wronski2019(frames, 2, flow=flow_from_homographies(H, (16, 20))).image
        torch.testing.assert_close(a, b)


class TestKernel:
    def test_edge_aligned(self):
        img = torch.zeros(1, 1, 16, 16)
        img[..., 8:, :] = 1.0  # horizontal edge: gradient along y
        a, b, c = kernel_covariance_Wronski2019(img)[0, :, 8, 8].tolist()
        assert c > 3 * a  # inverse variance larger across (y) than along (x)
        assert abs(b) < 1e-6 * c

    def test_flat_is_isotropic_denoise(self):
        a, b, c = kernel_covariance_Wronski2019(torch.full((1, 1, 8, 8), 0.5))[0, :, 4, 4].tolist()
        s = DEFAULT_KERNEL["k_detail"] * DEFAULT_KERNEL["k_denoise"]
        assert a == pytest.approx(1 / s**2, rel=1e-5) and c == pytest.approx(a) and b == pytest.approx(0)

    def test_exception(self):
        with pytest.raises(ValueError, match="k_detail must be > 0"):
            kernel_covariance_Wronski2019(torch.zeros(1, 1, 8, 8), k_detail=0)


class TestRobustness:
    def test_disagreeing_frame_rejected(self):
        ref = torch.full((3, 20, 20), 0.4)
        frames = torch.stack([ref, ref.clone()])
        frames[1, :, 3:7, 3:7] = 0.9
        R = robustness_Wronski2019(ref, frames, (torch.zeros(1), torch.full((1,), 1e-4)))
        assert R.shape == (2, 1, 20, 20)
        assert float(R[0].min()) == 1.0
        assert float(R[1, 0, 5, 5]) == 0.0  # inside the change
        assert float(R[1, 0, 15, 15]) == 1.0  # far from it


def _correlated_noise(n, c, h, w, sigma, g):
    """``(n, c, h, w)`` white noise box-blurred over 3x3 (spatially correlated, as a JPEG's or a phone
    ISP's), per-pixel standard deviation ``sigma``."""
    z = torch.randn(n, c, h + 2, w + 2, generator=g) * (3 * sigma)
    return F.avg_pool2d(z, 3, 1)


class TestRobustnessCalibration:
    """The noise floor calibrated on the flat pixels (``calibrate``): correlated noise, which 3x3 means do
    not average down, is not taken for motion; a moving block or a shifted frame still is."""

    sigma = 0.01

    def _noise(self):
        return (torch.zeros(1), torch.full((1,), self.sigma**2))

    def test_correlated_noise_accepted_only_calibrated(self):
        g = torch.Generator().manual_seed(0)
        frames = 0.5 + _correlated_noise(6, 3, 48, 48, self.sigma, g)
        off = robustness_Wronski2019(frames[0], frames, self._noise(), calibrate=0)
        on = robustness_Wronski2019(frames[0], frames, self._noise())
        assert float(off[1:].mean()) < 0.15  # the one-pixel noise model reads the correlation as motion
        # calibrated: accepted as much as white noise of the model's variance is without calibration
        white = 0.5 + self.sigma * torch.randn(6, 3, 48, 48, generator=g)
        ref_level = float(robustness_Wronski2019(white[0], white, self._noise(), calibrate=0)[1:].mean())
        assert float(on[1:].mean()) > max(ref_level - 0.05, 0.7)

    def test_moving_block_still_rejected(self):
        g = torch.Generator().manual_seed(1)
        frames = 0.5 + _correlated_noise(3, 3, 48, 48, self.sigma, g)
        frames[1, :, 10:22, 10:22] += 0.1  # an object of 10 noise sigmas in frame 1 only
        R = robustness_Wronski2019(frames[0], frames, self._noise())
        assert float(R[1, 0, 12:20, 12:20].max()) == 0.0
        assert float(R[1, 0, 30:, 30:].mean()) > 0.8 and float(R[2].mean()) > 0.7

    def test_offset_frame_still_rejected(self):
        g = torch.Generator().manual_seed(2)
        frames = 0.5 + _correlated_noise(2, 3, 32, 32, self.sigma, g)
        frames[1] += 0.05  # the whole frame brighter: not noise (|z| is about its median)
        assert float(robustness_Wronski2019(frames[0], frames, self._noise())[1].mean()) < 0.05

    def test_white_noise_unchanged(self):
        g = torch.Generator().manual_seed(3)
        frames = _texture(24, 32, g)[None].repeat(5, 1, 1, 1) + 0.01 * torch.randn(5, 3, 24, 32, generator=g)
        H = _eye(5)
        on = merge_Wronski2019(frames, 2, H_ref_src=H)
        off = merge_Wronski2019(frames, 2, H_ref_src=H, robustness={"calibrate": 0})
        assert on.calibration == [1.0] * 5
        assert torch.equal(on.image, off.image) and torch.equal(on.robustness, off.robustness)

    def test_merge_reports_calibration(self):
        g = torch.Generator().manual_seed(4)
        frames = 0.5 + _correlated_noise(4, 1, 40, 40, self.sigma, g)
        out = merge_Wronski2019(frames, 2, H_ref_src=_eye(4), noise_profile=(0.0, self.sigma**2))
        c = out.calibration
        assert c[0] == 1.0 and all(v > 2 for v in c[1:])
        assert out.to_dict()["noise_calibration"][1] == round(c[1], 4)
        off = merge_Wronski2019(frames, 2, H_ref_src=_eye(4), noise_profile=(0.0, self.sigma**2),
                                robustness={"calibrate": 0})  # fmt: skip
        assert off.calibration == [1.0] * 4
        assert float(out.robustness[1:].mean()) > float(off.robustness[1:].mean()) + 0.3


class TestMerge:
    def test_smoke_shapes_real_scale(self):
        g = torch.Generator().manual_seed(0)
        frames = _texture(12, 18, g)[None].repeat(2, 1, 1, 1)
        out = merge_Wronski2019(frames, 1.5, H_ref_src=_eye(2))
        assert out.image.shape == (3, 18, 27) and out.weight.shape == (3, 18, 27)
        assert out.robustness.shape == (2, 1, 12, 18)
        assert set(out.to_dict()) == {
            "noise_alpha",
            "noise_beta",
            "noise_source",
            "robustness_mean",
            "noise_calibration",
        }

    def test_constant_exact(self):
        frames = torch.full((4, 3, 10, 12), 0.3)
        H = _eye(4)
        H[1:, 0, 2] = torch.tensor([0.3, -0.6, 1.2])
        out = merge_Wronski2019(frames, 2.5, H_ref_src=H).image
        torch.testing.assert_close(out, torch.full_like(out, 0.3))

    def test_static_burst_returns_reference(self):
        """Identical frames at x1: each output pixel is its own sample plus its 8 neighbours weighted by
        at most exp(-1 / (2 s^2)) (edge) / exp(-1 / s^2) (corner), s = the largest kernel std
        max(k_detail k_stretch 2, k_detail k_denoise) = 0.3 LR px:
        |out - ref| <= 0.016 * max |neighbour - ref|."""
        g = torch.Generator().manual_seed(1)
        ref = torch.rand(3, 20, 24, generator=g)
        out = merge_Wronski2019(ref[None].repeat(5, 1, 1, 1), 1, H_ref_src=_eye(5)).image
        kp = DEFAULT_KERNEL
        s = max(kp["k_detail"] * kp["k_stretch"] * 2, kp["k_detail"] * kp["k_denoise"])
        wsum = 4 * math.exp(-1 / (2 * s * s)) + 4 * math.exp(-1 / (s * s))
        bound = wsum / (1 + wsum)
        assert bound < 0.016
        assert float((out - ref).abs().max()) <= bound + 1e-6

    def test_subpixel_burst_beats_bicubic(self):
        """An aliased texture (detail up to 2/3 of the HR Nyquist rate) seen at all four half-pixel phases."""
        g = torch.Generator().manual_seed(2)
        hr = _texture(72, 80, g, channels=1, div=1.5)
        frames, H, gt = _shifted_burst(hr, 2, [(0, 0), (1, 0), (0, 1), (1, 1), (1, -1), (-1, 1)])
        out = merge_Wronski2019(frames, 2, H_ref_src=H).image
        bic = F.interpolate(frames[:1], scale_factor=2, mode="bicubic", align_corners=False)[0]
        b = 6
        err_merge = (out - gt)[:, b:-b, b:-b].pow(2).mean()
        err_bic = (bic - gt)[:, b:-b, b:-b].pow(2).mean()
        assert float(err_merge) < 0.85 * float(err_bic)

    def test_raw_samples_in_own_channel(self):
        rgb = torch.tensor([0.8, 0.3, 0.1])
        for cfa, idx in (("RGGB", ((0, 1), (1, 2))), ("GBRG", ((1, 2), (0, 1)))):
            mos = torch.empty(3, 1, 12, 16)
            for dy in range(2):
                for dx in range(2):
                    mos[:, 0, dy::2, dx::2] = rgb[idx[dy][dx]]
            H = _eye(3)
            H[1, 0, 2], H[2, 1, 2] = 0.7, -0.4
            out = merge_Wronski2019(mos, 2, H_ref_src=H, cfa=cfa)
            assert out.image.shape == (3, 24, 32)
            torch.testing.assert_close(out.image, rgb.view(3, 1, 1).expand(3, 24, 32), atol=1e-5, rtol=0)

    def test_raw_colour_scene(self):
        """A smooth colour scene mosaicked: the merged RGB is close to the scene (no demosaic step)."""
        g = torch.Generator().manual_seed(3)
        hr = _texture(52, 60, g)
        shifts = [(0, 0), (1, 0), (0, 1), (1, 1), (2, 1), (1, 2), (3, 0), (0, 3)]
        frames, H, gt = _shifted_burst(hr, 1, shifts)
        mos = frames.new_empty(len(shifts), 1, *frames.shape[-2:])
        idx = ((0, 1), (1, 2))
        for dy in range(2):
            for dx in range(2):
                mos[:, 0, dy::2, dx::2] = frames[:, idx[dy][dx], dy::2, dx::2]
        out = merge_Wronski2019(mos, 1, H_ref_src=H, cfa="RGGB").image
        assert float((out - gt)[:, 3:-3, 3:-3].abs().mean()) < 0.02

    def test_confidence_zero_ignores_frame(self):
        g = torch.Generator().manual_seed(4)
        ref = _texture(14, 14, g)
        frames = torch.stack([ref, torch.rand(3, 14, 14, generator=g)])
        conf = torch.ones(2, 1, 14, 14)
        conf[1] = 0
        a = merge_Wronski2019(frames, 2, H_ref_src=_eye(2), confidence=conf, robust=False).image
        b = merge_Wronski2019(frames[:1], 2, H_ref_src=_eye(1)).image
        torch.testing.assert_close(a, b)

    def test_fill_rejected_static_burst_has_no_fill(self):
        # every frame accepted everywhere: the fill's weight falls to its floor (1e-6), as with fill_weight=0
        g = torch.Generator().manual_seed(11)
        frames = _texture(14, 16, g)[None].repeat(4, 1, 1, 1)
        H = _eye(4)
        a = merge_Wronski2019(frames, 2, H_ref_src=H)
        b = merge_Wronski2019(frames, 2, H_ref_src=H, fill_weight=0.0, fill_rejected=False)
        c = merge_Wronski2019(frames, 2, H_ref_src=H, fill_rejected=False)
        torch.testing.assert_close(a.image, b.image, rtol=0, atol=1e-5)
        assert float((c.image - b.image).abs().max()) > 1e-3  # the constant fill does change it
        torch.testing.assert_close(a.weight, c.weight)  # the weight excludes the fill in both modes

    def test_fill_rejected_full_weight_where_others_rejected(self):
        # the other frames carry no weight: the full fill weight, i.e. the reference merged alone
        g = torch.Generator().manual_seed(12)
        frames = torch.stack([_texture(12, 14, g), *torch.rand(2, 3, 12, 14, generator=g)])
        conf = torch.ones(3, 1, 12, 14)
        conf[1:] = 0
        a = merge_Wronski2019(frames, 2, H_ref_src=_eye(3), confidence=conf, robust=False).image
        b = merge_Wronski2019(frames[:1], 2, H_ref_src=_eye(1)).image
        torch.testing.assert_close(a, b)

    def test_tiling_invariant(self):
        g = torch.Generator().manual_seed(5)
        frames = _texture(16, 20, g)[None].repeat(3, 1, 1, 1) + 0.01 * torch.randn(3, 3, 16, 20, generator=g)
        H = _eye(3)
        H[1:, 0, 2] = torch.tensor([0.5, -0.3])
        a = merge_Wronski2019(frames, 2, H_ref_src=H).image
        b = merge_Wronski2019(frames, 2, H_ref_src=H, tile_pixels=100).image
        torch.testing.assert_close(a, b)

    @pytest.mark.parametrize(("cfa", "scale"), [(None, 1.7), ("RGGB", 2), (None, 3)])
    def test_tiling_invariant_any_band(self, cfa, scale):
        # bands of whole output rows: the result does not depend on the band size (1 row ... all)
        g = torch.Generator().manual_seed(9)
        frames = _texture(14, 18, g)[None].repeat(3, 1, 1, 1) + 0.01 * torch.randn(3, 3, 14, 18, generator=g)
        if cfa:
            frames = frames[:, 1:2]
        H = _eye(3)
        H[1:, 0, 2] = torch.tensor([0.5, -0.3])
        H[2, 2, 0] = 1e-3
        full = merge_Wronski2019(frames, scale, H_ref_src=H, cfa=cfa, tile_pixels=1 << 30)
        for tp in (1, 37, 500):
            part = merge_Wronski2019(frames, scale, H_ref_src=H, cfa=cfa, tile_pixels=tp)
            torch.testing.assert_close(part.image, full.image, rtol=1e-6, atol=1e-6)
            torch.testing.assert_close(part.weight, full.weight, rtol=1e-6, atol=1e-6)

    def test_band_size_invariant_with_flow(self):
        # the default bands (BAND_PIXELS_CPU on the CPU) and any other size: the same pixels up to float
        # rounding. Not bit for bit in general: the band's upsampled maps may differ from the whole
        # image's by an ulp (torch's kernel; 1000 x 1000 frames match exactly), and on this rough flow
        # an ulp can move a sample across a frame edge or a floor(): a weight of ~1e-5 in or out
        g = torch.Generator().manual_seed(12)
        frames = _texture(40, 52, g)[None].repeat(4, 1, 1, 1) + 0.01 * torch.randn(4, 3, 40, 52, generator=g)
        flow = 0.6 * torch.randn(4, 2, 1, 1, generator=g) + 0.2 * torch.rand(4, 2, 40, 52, generator=g)
        flow[0] = 0
        full = merge_Wronski2019(frames, 2, flow=flow, tile_pixels=1 << 30)
        for tp in (None, 1, 104 * 7, 3000):
            part = merge_Wronski2019(frames, 2, flow=flow, tile_pixels=tp)
            torch.testing.assert_close(part.image, full.image, rtol=0, atol=1e-5)
            torch.testing.assert_close(part.weight, full.weight, rtol=0, atol=1e-4)
        assert torch.equal(merge_Wronski2019(frames, 2, flow=flow).image, full.image)  # one band here

    def test_concurrent_bands_equal_one_thread(self):
        # workers=None at several threads: the bands concurrently, one thread each: the 1-thread result
        g = torch.Generator().manual_seed(13)
        frames = _texture(40, 52, g)[None].repeat(4, 1, 1, 1) + 0.01 * torch.randn(4, 3, 40, 52, generator=g)
        flow = 0.6 * torch.randn(4, 2, 1, 1, generator=g) + 0.2 * torch.rand(4, 2, 40, 52, generator=g)
        flow[0] = 0
        threads = torch.get_num_threads()
        try:
            torch.set_num_threads(1)
            one = merge_Wronski2019(frames, 2, flow=flow, tile_pixels=104 * 9)
            torch.set_num_threads(3)
            many = merge_Wronski2019(frames, 2, flow=flow, tile_pixels=104 * 9, workers=None)
            assert torch.get_num_threads() == 3  # restored
        finally:
            torch.set_num_threads(threads)
        assert torch.equal(one.image, many.image) and torch.equal(one.weight, many.weight)

    def test_workers_option(self):
        g = torch.Generator().manual_seed(14)
        frames = _texture(20, 26, g)[None].repeat(3, 1, 1, 1) + 0.01 * torch.randn(3, 3, 20, 26, generator=g)
        H = _eye(3)
        H[1:, 0, 2] = torch.tensor([0.5, -0.3])
        threads = torch.get_num_threads()
        try:
            torch.set_num_threads(1)
            one = merge_Wronski2019(frames, 2, H_ref_src=H, tile_pixels=200, workers=1)
            two = merge_Wronski2019(frames, 2, H_ref_src=H, tile_pixels=200, workers=2)
        finally:
            torch.set_num_threads(threads)
        assert torch.equal(one.image, two.image) and torch.equal(one.weight, two.weight)
        with pytest.raises(ValueError, match="workers"):
            merge_Wronski2019(frames, 2, H_ref_src=H, workers=0)

    def test_autograd_path_equals_inplace_path(self):
        g = torch.Generator().manual_seed(10)
        frames = torch.rand(3, 3, 12, 10, generator=g)
        H = _eye(3)
        H[1:, 1, 2] = torch.tensor([0.4, -0.6])
        a = merge_Wronski2019(frames, 2, H_ref_src=H)
        b = merge_Wronski2019(frames.clone().requires_grad_(True), 2, H_ref_src=H)
        torch.testing.assert_close(b.image.detach(), a.image)
        torch.testing.assert_close(b.weight.detach(), a.weight)
        assert a.weight.shape == a.image.shape == (3, 24, 20)

    def test_deterministic_and_dtype(self):
        g = torch.Generator().manual_seed(6)
        frames = torch.rand(3, 1, 10, 12, generator=g, dtype=torch.float64)
        H = _eye(3, torch.float64)
        H[1:, 1, 2] = torch.tensor([0.5, 0.25], dtype=torch.float64)
        a = merge_Wronski2019(frames, 2, H_ref_src=H)
        b = merge_Wronski2019(frames, 2, H_ref_src=H)
        assert a.image.dtype == torch.float64
        assert torch.equal(a.image, b.image)

    def test_autograd(self):
        g = torch.Generator().manual_seed(7)
        frames = torch.rand(2, 3, 8, 8, generator=g, requires_grad=True)
        out = merge_Wronski2019(frames, 2, H_ref_src=_eye(2)).image
        out.sum().backward()
        assert frames.grad is not None and bool(torch.isfinite(frames.grad).all())
        assert float(frames.grad.abs().sum()) > 0

    def test_module(self):
        frames = torch.full((2, 3, 8, 8), 0.5)
        assert HandheldMerge(2)(frames, H_ref_src=_eye(2)).image.shape == (3, 16, 16)

    @pytest.mark.parametrize(
        ("kwargs", "match", "exc"),
        [
            ({"frames": torch.zeros(1, 2, 3, 8, 8)}, "frames", ShapeError),
            ({"frames": torch.full((2, 3, 8, 8), float("nan"))}, "NaN|finite", ValueError),
            ({"scale": 0.5}, "scale must be a real number >= 1", ValueError),
            ({"H_ref_src": None}, "exactly one of flow", ValueError),
            ({"flow": torch.zeros(2, 2, 8, 8)}, "exactly one of flow", ValueError),
            ({"H_ref_src": _eye(3)}, r"H_ref_src must be \(2, 3, 3\)", ShapeError),
            ({"reference": 2}, "reference 2 is not a frame index", BurstError),
            ({"cfa": "RGGB"}, "mosaics must have 1 channel", ShapeError),
            ({"kernel": {"k_foo": 1}}, "unknown kernel parameter", ValueError),
            ({"robustness": {"x": 1}}, "unknown robustness parameter", ValueError),
            ({"confidence": torch.ones(2, 1, 4, 4)}, "confidence must be", ShapeError),
            ({"noise_profile": (-1.0, 0.0)}, "noise_profile", ValueError),
        ],
    )
    def test_exception(self, kwargs, match, exc):
        args = {"frames": torch.full((2, 3, 8, 8), 0.5), "scale": 2, "H_ref_src": _eye(2)}
        args.update(kwargs)
        with pytest.raises(exc, match=match):
            merge_Wronski2019(args.pop("frames"), args.pop("scale"), **args)

    def test_odd_mosaic(self):
        with pytest.raises(ShapeError, match="even sizes"):
            merge_Wronski2019(torch.zeros(2, 1, 9, 8), 2, H_ref_src=_eye(2), cfa="RGGB")

    @pytest.mark.cuda
    def test_cuda_matches_cpu(self):
        g = torch.Generator().manual_seed(8)
        frames = torch.rand(3, 3, 16, 16, generator=g)
        H = _eye(3)
        H[1:, 0, 2] = torch.tensor([0.5, -0.25])
        a = merge_Wronski2019(frames, 2, H_ref_src=H).image
        b = merge_Wronski2019(frames.cuda(), 2, H_ref_src=H.cuda()).image
        assert b.device.type == "cuda"
        torch.testing.assert_close(b.cpu(), a, atol=1e-4, rtol=1e-4)
        mos = frames[:, :1].cuda()
        assert merge_Wronski2019(mos, 2, H_ref_src=H.cuda(), cfa="RGGB").image.device.type == "cuda"
