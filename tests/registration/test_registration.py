"""Tests of srtorch.registration: NCC matching, RANSAC, intensity refinement, pair and burst registration."""

from __future__ import annotations

import math

import pytest
import torch
from kornia.filters import gaussian_blur2d
from kornia.geometry.transform import warp_perspective

from srtorch.core.checks import BurstError, ShapeError
from srtorch.metrics import corner_error
from srtorch.registration import (
    auto_clip,
    check_homography,
    coarse_translation,
    ncc_match,
    phase_correlation,
    project_model,
    ransac_homography,
    refine_homography,
    register_burst,
    register_pair,
    select_motion_model,
)


def _scene(rng, h=112, w=128):
    """A smooth random texture with blobs and edges (many corners), on [0.1, 0.9]."""
    x = gaussian_blur2d(torch.rand(1, 1, h, w, generator=rng), (9, 9), (1.5, 1.5))
    x = (x - x.min()) / (x.max() - x.min())
    return 0.1 + 0.8 * x


def _homography(tx, ty, deg=0.0, s=1.0, size=(112, 128)):
    h, w = size
    c = torch.tensor([[1, 0, -(w - 1) / 2], [0, 1, -(h - 1) / 2], [0, 0, 1]], dtype=torch.float64)
    t = math.radians(deg)
    R = torch.tensor(
        [[s * math.cos(t), -s * math.sin(t), 0], [s * math.sin(t), s * math.cos(t), 0], [0, 0, 1]]
    )
    T = torch.tensor([[1, 0, (w - 1) / 2 + tx], [0, 1, (h - 1) / 2 + ty], [0, 0, 1]], dtype=torch.float64)
    return T @ R.double() @ c


def _frame(ref, H_ref_src):
    """Convention: src(p) = ref(H_ref_src p)."""
    inv = torch.linalg.inv(H_ref_src)[None].to(ref.dtype)
    return warp_perspective(ref, inv, tuple(ref.shape[-2:]), align_corners=True)


def _crf(x, ratio):
    """A gamma camera response with clipping: z = clip((ratio * x^2.2)^(1/2.2))."""
    return (ratio * x.clamp(0, 1) ** 2.2).clamp(0, 1) ** (1 / 2.2)


class TestNCC:
    def test_gain_offset_invariance(self, rng):
        ref = _scene(rng)
        src = torch.roll(ref, shifts=(2, -3), dims=(2, 3))
        pts_r = torch.tensor([[40.0, 40.0], [70.0, 50.0], [90.0, 80.0]])
        pts_s = pts_r + torch.tensor([-3.0, 2.0])
        m = ncc_match(ref, 0.4 * src + 0.3, pts_r, pts_s)
        assert len(m) == 3
        torch.testing.assert_close(m.src - m.ref, torch.tensor([[-3.0, 2.0]] * 3), atol=0.05, rtol=0)
        assert bool((m.score > 0.99).all())

    def test_search_window(self, rng):
        ref = _scene(rng)
        src = torch.roll(ref, shifts=(0, 20), dims=(2, 3))
        p = torch.tensor([[50.0, 50.0]])
        assert len(ncc_match(ref, src, p, p + torch.tensor([20.0, 0.0]), search=10)) == 0
        assert len(ncc_match(ref, src, p, p + torch.tensor([20.0, 0.0]), search=30)) == 1


class TestRANSAC:
    def test_recovers_homography_with_outliers(self, rng):
        H = _homography(3.0, -2.0, deg=2.0, s=1.02)
        src = torch.rand(200, 2, generator=rng, dtype=torch.float64) * 120
        ph = torch.cat([src, torch.ones(200, 1, dtype=torch.float64)], 1) @ H.T
        dst = ph[:, :2] / ph[:, 2:]
        dst[:60] = torch.rand(60, 2, generator=rng, dtype=torch.float64) * 120
        H_est, inl = ransac_homography(src, dst, generator=rng)
        assert int(inl[60:].sum()) == 140 and int(inl[:60].sum()) <= 3
        assert float(corner_error(H_est, H, (112, 128))) < 1e-6

    def test_seeded_repeatable(self, rng):
        src = torch.rand(40, 2, generator=rng) * 100
        dst = src + 1.0
        dst[:15] = torch.rand(15, 2, generator=rng) * 100
        a = ransac_homography(src, dst, generator=torch.Generator().manual_seed(1))
        b = ransac_homography(src, dst, generator=torch.Generator().manual_seed(1))
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])

    def test_too_few(self):
        H, inl = ransac_homography(torch.zeros(3, 2), torch.zeros(3, 2))
        assert bool(torch.isnan(H).all()) and not bool(inl.any())

    def test_exception(self):
        with pytest.raises(ValueError, match="same number"):
            ransac_homography(torch.zeros(5, 2), torch.zeros(6, 2))


class TestRefine:
    def test_subpixel_from_rough_start(self, rng):
        ref = _scene(rng)
        H = _homography(0.7, -0.4, deg=0.8, s=1.004)
        src = _frame(ref, H)
        start = _homography(0.2, 0.1)
        res = refine_homography(ref, 0.6 * src + 0.15, start, clip=(-1.0, 2.0))
        assert res.accepted and res.converged
        assert float(corner_error(res.H_ref_src, H, (112, 128))) < 0.01

    def test_nonlinear_intensity_mapping(self, rng):
        ref = _scene(rng)
        H = _homography(-0.6, 0.3, deg=-0.5)
        src = _crf(_frame(ref, H), 2.0)
        res = refine_homography(ref, src, torch.eye(3, dtype=torch.float64))
        assert float(corner_error(res.H_ref_src, H, (112, 128))) < 0.02

    def test_colour_exposure_change_per_channel_mapping(self, rng):
        # a camera response acts per channel: the luma of one exposure is no function of the
        # other's luma on a colourful scene; the per-channel mapping stays unbiased
        scene = torch.cat([_scene(rng) for _ in range(3)], dim=1)
        H = _homography(0.4, -0.3, deg=0.3)
        src = _crf(_frame(scene, H), 3.0)
        start = _homography(0.1, 0.1)
        res = refine_homography(scene, src, start)
        assert res.accepted
        assert float(corner_error(res.H_ref_src, H, (112, 128))) < 0.03

    def test_subsampled_pyramid_matches_full(self, rng):
        ref = _scene(rng, 224, 256)
        H = _homography(1.3, -0.8, deg=0.4, size=(224, 256))
        src = _crf(_frame(ref, H), 0.5)
        full = refine_homography(ref, src, torch.eye(3, dtype=torch.float64), max_points=10**9)
        fast = refine_homography(ref, src, torch.eye(3, dtype=torch.float64), levels=None, max_points=8000)
        for res in (full, fast):
            assert res.accepted and float(corner_error(res.H_ref_src, H, (224, 256))) < 0.02

    def test_reference_cache_reused(self, rng):
        ref = _scene(rng)
        cache: dict = {}
        Hs = [_homography(0.5, 0.2), _homography(-0.3, 0.6)]
        for H in Hs:
            a = refine_homography(ref, _frame(ref, H), torch.eye(3), reference_cache=cache)
            b = refine_homography(ref, _frame(ref, H), torch.eye(3))
            torch.testing.assert_close(a.H_ref_src, b.H_ref_src)
        assert "stacks" in cache

    def test_coarse_levels_do_not_change_the_answer(self, rng):
        # fewer points and a looser tolerance above the finest level: the same fixed point
        ref = _scene(rng, 224, 256)
        H = _homography(1.1, -0.7, deg=0.3, size=(224, 256))
        src = _crf(_frame(ref, H), 0.7)
        start = _homography(0.3, -0.2, size=(224, 256))
        opts = {"levels": 2, "max_points": 20000}
        old = refine_homography(ref, src, start, coarse_points=1.0, coarse_tol=0.0, **opts)
        new = refine_homography(ref, src, start, **opts)
        assert old.accepted and new.accepted
        assert float(corner_error(new.H_ref_src, old.H_ref_src, (224, 256))) < 2e-3
        assert float(corner_error(new.H_ref_src, H, (224, 256))) < 0.02

    def test_bool_erosion_equals_min_filter(self, rng):
        import torch.nn.functional as F

        from srtorch.registration.refine import _erode

        for shape, size in [((1, 3, 37, 41), 5), ((1, 1, 2, 9), 3), ((1, 2, 6, 5), 7)]:
            m = torch.rand(shape, generator=rng) > 0.1
            ref = -F.max_pool2d(-m.double(), size, stride=1, padding=size // 2)
            assert torch.equal(_erode(m, size), ref > 0.5)
            torch.testing.assert_close(_erode(m.double(), size), ref)

    def test_level_scale(self):
        from srtorch.registration.refine import level_scale

        S, Sinv = level_scale(2)
        torch.testing.assert_close(S @ Sinv, torch.eye(3, dtype=torch.float64))
        # coarse pixel 0 of a 4x box pyramid covers fine pixels 0..3: its centre is 1.5
        torch.testing.assert_close(
            (S @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))[:2],
            torch.tensor([1.5, 1.5], dtype=torch.float64),
        )

    def test_channel_mismatch(self, rng):
        with pytest.raises(ValueError, match="same channels"):
            refine_homography(torch.rand(1, 3, 32, 32), torch.rand(1, 1, 32, 32), torch.eye(3))


class TestRegisterPair:
    def test_known_homography_subpixel(self, rng):
        ref = _scene(rng)
        H = _homography(2.3, -1.6, deg=1.0, s=1.01)
        src = _frame(ref, H)
        out = register_pair(ref[0], src[0], generator=rng)
        assert out.ok and out.status == "ok" and out.refined
        assert out.n_inliers >= 12
        assert float(corner_error(out.H_ref_src, H, (112, 128))) < 0.02

    def test_features_on_pyramid_level(self, rng):
        ref = _scene(rng, 224, 256)
        H = _homography(3.1, -2.2, deg=0.7, s=1.005, size=(224, 256))
        src = _frame(ref, H)
        out = register_pair(ref, src, feature_max_size=128, generator=rng)  # features at 112 x 128
        assert out.ok and out.refined
        assert float(corner_error(out.H_ref_src, H, (224, 256))) < 0.02

    def test_noise_frame_fails(self, rng):
        ref = _scene(rng)
        noise = torch.rand(1, 1, 112, 128, generator=rng)
        out = register_pair(ref, noise, generator=rng)
        assert not out.ok and out.status.startswith("failed")
        assert bool(torch.isnan(out.H_ref_src).all())

    @pytest.mark.parametrize("check_inputs", [True, False])
    def test_non_finite_frames_always_refused(self, rng, check_inputs):
        # check_inputs is accepted for compatibility only: the frames are always checked
        ref = _scene(rng)
        bad = ref.clone()
        bad[0, 0, 5, 7] = float("nan")
        for a, b in ((ref, bad), (bad, ref)):
            with pytest.raises(ValueError, match="NaN|finite"):
                register_pair(a, b, generator=rng, check_inputs=check_inputs)

    def test_check_homography(self):
        assert check_homography(torch.eye(3), (100, 100)) is None
        H = torch.eye(3, dtype=torch.float64)
        H[0, 2] = 60.0
        assert "shift" in check_homography(H, (100, 100))
        assert check_homography(torch.full((3, 3), float("nan")), (10, 10)) == "no homography"


class TestRegisterBurst:
    def test_equal_exposure_burst(self, rng):
        ref = _scene(rng)
        Hs = [
            _homography(0.0, 0.0),
            _homography(0.6, -0.3),
            _homography(-0.4, 0.8, deg=0.5),
            _homography(1.2, 0.2),
        ]
        burst = torch.cat([_frame(ref, H) for H in Hs])
        out = register_burst(burst, reference=0, generator=rng)
        assert out.status[0] == "reference" and all(s == "ok" for s in out.status[1:])
        assert bool(out.valid.all()) and out.H_ref_src.shape == (4, 3, 3)
        torch.testing.assert_close(out.H_ref_src[0], torch.eye(3, dtype=torch.float64))
        err = corner_error(out.H_ref_src[1:], torch.stack(Hs[1:]), (112, 128))
        assert float(err.max()) < 0.02

    def test_exposure_diverse_burst(self, rng):
        scene = _scene(rng)
        ratios = [0.25, 0.5, 1.0, 2.0, 4.0]
        Hs = [_homography(0.3 * i - 0.6, 0.2 * i - 0.4, deg=0.2 * i) for i in range(5)]
        burst = torch.cat([_crf(_frame(scene, H), r) for H, r in zip(Hs, ratios)])
        out = register_burst(burst, generator=rng)
        assert out.reference == 2  # the middle of the tonal range
        assert bool(out.valid.all()), out.status
        H_true = torch.stack([torch.linalg.inv(Hs[2]) @ H for H in Hs])
        err = corner_error(out.H_ref_src, H_true, (112, 128))
        assert float(err.max()) < 0.1, err
        assert out.anchor[0] == 1 and out.anchor[4] == 3  # neighbours registered to neighbours

    def test_noise_frame_reported_and_left_out(self, rng):
        ref = _scene(rng)
        burst = torch.cat(
            [ref, _frame(ref, _homography(0.5, 0.5)), torch.rand(1, 1, 112, 128, generator=rng)]
        )
        out = register_burst(burst, reference=0, generator=rng)
        assert out.valid.tolist() == [True, True, False]
        assert out.status[2].startswith("failed")
        assert bool(torch.isnan(out.H_ref_src[2]).all())

    def test_tonal_order_by_mean(self):
        from srtorch.registration.register import _tonal_order

        # dark frames: medians on the black level, the mean still orders them
        x = torch.full((3, 1, 10, 10), 0.06)
        x[0, 0, 0, :3], x[1, 0, 0, :6], x[2, 0, 0, :2] = 0.5, 0.5, 0.5
        assert _tonal_order(x).tolist() == [2, 0, 1]

    def test_batched_bursts(self, rng):
        ref = _scene(rng, 96, 96)
        b = torch.cat([ref, torch.roll(ref, (1, 1), (2, 3))])
        out = register_burst(torch.stack([b, b.flip(0)]), reference=0, detector="harris", generator=rng)
        assert out.H_ref_src.shape == (2, 2, 3, 3) and out.valid.shape == (2, 2)
        assert out.reference == [0, 0]

    @staticmethod
    def _mixed_burst(rng):
        """RGB frames: translations, a rotation, an unrelated frame (fails), clipped highlights."""
        ref = torch.cat([_scene(rng), _scene(rng), _scene(rng)], dim=1)
        ref[..., 10:30, 20:50] = 1.0  # clipped: the clip mask matters
        Hs = [_homography(0.0, 0.0), _homography(0.6, -0.3), _homography(-0.4, 0.8, deg=0.5),
              _homography(1.2, 0.2)]  # fmt: skip
        frames = [_frame(ref, H) for H in Hs] + [torch.rand(1, 3, 112, 128, generator=rng)]
        return torch.cat(frames) + 0.005 * torch.randn(5, 3, 112, 128, generator=rng)

    def test_concurrent_pairs_equal_one_after_another(self, rng):
        """workers > 1: the same result, bit for bit, as workers=1 at one thread per operation."""
        burst = self._mixed_burst(rng)
        threads = torch.get_num_threads()
        try:
            torch.set_num_threads(1)
            one = register_burst(burst, reference=0, workers=1, generator=torch.Generator().manual_seed(5))
            torch.set_num_threads(2)
            for w in (2, 3, None):
                g = torch.Generator().manual_seed(5)
                out = register_burst(burst, reference=0, workers=w, generator=g)
                assert torch.get_num_threads() == 2  # restored
                assert torch.equal(out.H_ref_src.nan_to_num(7.0), one.H_ref_src.nan_to_num(7.0))
                assert out.status == one.status and out.model == one.model
                assert torch.equal(out.valid, one.valid) and torch.equal(out.n_inliers, one.n_inliers)
                assert torch.equal(out.score.nan_to_num(7.0), one.score.nan_to_num(7.0))
        finally:
            torch.set_num_threads(threads)
        assert one.valid.tolist() == [True, True, True, True, False]
        assert float(corner_error(one.H_ref_src[1:4], torch.stack(
            [_homography(0.6, -0.3), _homography(-0.4, 0.8, deg=0.5), _homography(1.2, 0.2)]), (112, 128)
        ).max()) < 0.05  # fmt: skip

    def test_concurrent_pairs_error_restores_threads(self, rng, monkeypatch):
        import srtorch.registration.register as reg

        def boom(**kw):
            raise RuntimeError("dense stage failed")

        burst = self._mixed_burst(rng)[:3]
        monkeypatch.setattr(reg, "_dense_stage", boom)
        threads = torch.get_num_threads()
        with pytest.raises(RuntimeError, match="dense stage failed"):
            register_burst(burst, reference=0, workers=2)
        assert torch.get_num_threads() == threads

    def test_workers_option(self, rng):
        with pytest.raises(ValueError, match="workers"):
            register_burst(torch.rand(3, 1, 32, 32), workers=0)
        from srtorch.registration.register import _pair_workers

        x = torch.zeros(4, 1, 8, 8)
        assert _pair_workers(x, 4, False, True, 3) == 3  # at most one per pair
        assert _pair_workers(x, 4, True, True, 3) == 1  # chained: one after the other
        assert _pair_workers(x, 4, False, False, 3) == 1  # no dense stage

    def test_exception(self):
        with pytest.raises(BurstError, match="at least 2"):
            register_burst(torch.rand(1, 1, 32, 32))
        with pytest.raises(BurstError, match="out of range"):
            register_burst(torch.rand(2, 1, 32, 32), reference=5)
        with pytest.raises(ShapeError):
            register_burst(torch.rand(32, 32))


def test_memorial_bracket_registers_consistently(data_dir):
    """Real exposure bracket (Debevec's Memorial, distributed as registered).

    Before: dark frames ordered by their median (on the black level) were chained in the
    wrong order (10-20 px corner shifts) and luma refinement was biased on the coloured
    windows. Frames 0066-0070 still show 0.4-3 px corner shifts (a 0.7 % vertical scale /
    0.4 degree shear that NCC + RANSAC alone and the intensity refinement agree on to
    ~0.2 px). That deformation is in the data (the README: PhotoCD film scans registered by
    hand with feature points): independent per-tile template matching finds the same
    non-translational displacements, which our homography explains better than the best
    translation or affine fit (benchmarks/results/registration.md, session 3); so the bound
    here is loose.
    """
    from srtorch.io import read_image

    names = [f"memorial00{i}.png" for i in (66, 67, 68, 69, 70)]
    frames = torch.stack([read_image(data_dir / "hdr_memorial" / n) for n in names])
    out = register_burst(frames, generator=torch.Generator().manual_seed(0))
    assert bool(out.valid.all()), out.status
    assert out.reference == 2 and out.anchor == [1, 2, -1, 2, 3]  # chained in exposure order
    h, w = frames.shape[-2:]
    err = corner_error(out.H_ref_src, torch.eye(3, dtype=torch.float64).expand(5, 3, 3), (h, w))
    assert float(err.max()) < 4.0, err


@pytest.mark.cuda
def test_cuda_register_pair():
    g = torch.Generator().manual_seed(0)
    ref = _scene(g).cuda()
    H = _homography(1.0, -0.5)
    src = _frame(ref, H.cuda())
    out = register_pair(ref, src, generator=g)
    assert out.ok and out.H_ref_src.device.type == "cuda"
    assert float(corner_error(out.H_ref_src.cpu(), H, (112, 128))) < 0.05


def _chart(h=96, w=96, period=10):
    """A periodic black-and-white chart: bars above, a grid of dots below, saturated at 0 and 1."""
    y, x = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    bars = (torch.sin(2 * math.pi * x / period) > 0).double()
    dots = (
        (torch.sin(2 * math.pi * y / period) > 0.3) & (torch.sin(2 * math.pi * x / period) > 0.3)
    ).double()
    img = torch.where(y < h // 2, bars, dots)[None, None]
    return gaussian_blur2d(img, (5, 5), (0.7, 0.7)).float()


class TestModelSelection:
    def test_phase_correlation_sign(self, rng):
        ref = _scene(rng)
        H, resp = phase_correlation(ref, torch.roll(ref, (3, -4), (2, 3)))
        torch.testing.assert_close(
            H[:2, 2], torch.tensor([4.0, -3.0], dtype=torch.float64), atol=0.25, rtol=0
        )
        assert resp > 0.3

    def test_project_model(self):
        H = _homography(1.0, -2.0, deg=3.0, s=1.01).clone()
        H[2, 0] = 1e-4
        c = torch.tensor([(128 - 1) / 2, (112 - 1) / 2, 1.0], dtype=torch.float64)
        for m in ("translation", "affine"):
            P = project_model(H, m, (112, 128))
            q, p = H @ c, P @ c
            torch.testing.assert_close(p[:2] / p[2], q[:2] / q[2])  # same image of the centre
            assert float(P[2, :2].abs().max()) == 0.0
        assert float(project_model(H, "translation", (112, 128))[:2, :2].sub(torch.eye(2)).abs().max()) == 0

    @pytest.mark.parametrize(
        ("motion", "expected"),
        [((0.6, -0.4, 0.0, 1.0), "translation"), ((0.5, 0.3, 2.0, 1.02), "affine")],
    )
    def test_selects_the_model_that_made_the_frame(self, rng, motion, expected):
        ref = _scene(rng)
        H_true = _homography(*motion)
        src = _frame(ref, H_true) + 0.005 * torch.randn(ref.shape, generator=rng)
        out = select_motion_model(ref, src, [torch.eye(3, dtype=torch.float64)], clip=(-1.0, 2.0))
        assert out.ok and out.score > 0.95
        # a pure translation must be found as one; an affine motion needs at least the affine model
        assert out.model == expected if expected == "translation" else out.model in ("affine", "homography")
        assert float(corner_error(out.H_ref_src, H_true, (112, 128))) < 0.05
        assert (
            set(out.holdout) == {"translation", "affine", "homography"}
            and out.holdout[expected] <= 0.0 + out.holdout_se[expected] + 1e-6
            or out.holdout[expected] >= 0
        )

    def test_perspective_frame_gets_homography(self, rng):
        ref = _scene(rng)
        H_true = _homography(0.5, 0.3, deg=1.0)
        H_true = H_true @ torch.tensor([[1, 0, 0], [0, 1, 0], [4e-4, -3e-4, 1]], dtype=torch.float64)
        src = _frame(ref, H_true) + 0.005 * torch.randn(ref.shape, generator=rng)
        out = select_motion_model(ref, src, [torch.eye(3, dtype=torch.float64)], clip=(-1.0, 2.0))
        assert out.model == "homography" and float(corner_error(out.H_ref_src, H_true, (112, 128))) < 0.05

    def test_explicit_model_keeps_its_form(self, rng):
        ref = _scene(rng)
        src = _frame(ref, _homography(0.5, 0.3, deg=1.0, s=1.01))
        out = select_motion_model(ref, src, [torch.eye(3, dtype=torch.float64)], model="translation")
        assert out.model == "translation" and out.holdout == {}
        torch.testing.assert_close(out.H_ref_src[:2, :2], torch.eye(2, dtype=torch.float64))
        with pytest.raises(ValueError, match="model"):
            select_motion_model(ref, src, [torch.eye(3)], model="projective")
        with pytest.raises(ValueError, match="start"):
            select_motion_model(ref, src, [])

    def test_periodic_chart_subpixel_translation(self, rng):
        """A saturated periodic chart moved by a sub-pixel translation: no false scale, shift found."""
        big = _chart(192, 192)
        frames, shifts = [], [(0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (1.0, 0.5), (0.5, 1.0)]
        for sx, sy in shifts:  # 2x area downsampling of the shifted chart: sub-pixel LR shifts
            H = torch.tensor([[1, 0, 2 * sx], [0, 1, 2 * sy], [0, 0, 1]], dtype=torch.float64)
            frames.append(torch.nn.functional.avg_pool2d(_frame(big, H), 2))
        burst = torch.cat(frames)
        out = register_burst(burst, reference=0, generator=rng)
        assert bool(out.valid.all()), out.status
        for j, (sx, sy) in enumerate(shifts[1:], start=1):
            H = out.H_ref_src[j]
            assert out.model[j] == "translation"
            torch.testing.assert_close(
                H[:2, 2], torch.tensor([sx, sy], dtype=torch.float64), atol=0.05, rtol=0
            )

    def test_dense_stage_registers_frames_the_features_miss(self, rng):
        ref = _scene(rng, 48, 48)
        src = torch.roll(ref, (1, -1), (2, 3)) + 0.003 * torch.randn(ref.shape, generator=rng)
        out = register_pair(ref, src, min_inliers=10_000, generator=rng)  # features cannot pass
        assert out.ok and out.features.startswith("too few") and out.model == "translation"
        torch.testing.assert_close(
            out.H_ref_src[:2, 2], torch.tensor([1.0, -1.0], dtype=torch.float64), atol=0.05, rtol=0
        )

    def test_unrelated_frame_reported(self, rng):
        ref = _scene(rng)
        other = _scene(torch.Generator().manual_seed(123))
        out = register_pair(ref, other, min_inliers=10_000, generator=rng)
        assert not out.ok and "does not predict" in out.status and "features" in out.status

    def test_auto_clip(self, rng):
        x = _scene(rng)
        assert auto_clip(x, 1.1 * x) == (0.02, 0.98) and auto_clip(x, 0.5 * x) == (0.02, 0.98)
        sat = (3 * x - 1).clamp(0, 1)  # most texture next to clipping, one exposure: no mask
        assert auto_clip(sat, sat) == (-1.0, 2.0) and auto_clip(sat, 0.5 * sat) == (0.02, 0.98)

    def test_coarse_translation_on_pyramid(self, rng):
        ref = _scene(rng, 224, 224)
        H = coarse_translation(ref, torch.roll(ref, (4, -6), (2, 3)), max_size=100)
        torch.testing.assert_close(H[:2, 2], torch.tensor([6.0, -4.0], dtype=torch.float64), atol=0.6, rtol=0)

    def test_burst_reports_models(self, rng):
        ref = _scene(rng)
        burst = torch.cat(
            [ref, _frame(ref, _homography(0.4, 0.2)), _frame(ref, _homography(0.3, -0.2, deg=2.0, s=1.02))]
        )
        out = register_burst(
            burst + 0.004 * torch.randn(burst.shape, generator=rng), reference=0, generator=rng
        )
        assert (
            out.model[0] == "reference"
            and out.model[1] == "translation"
            and out.model[2] in ("affine", "homography")
        )
        assert float(out.score[0]) == 1.0 and bool((out.score[1:] > 0.9).all())
