"""Tests of srtorch.registration.local: tile alignment, dense flow, inversion, errors."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from kornia.filters import gaussian_blur2d

from srtorch.core.checks import ShapeError
from srtorch.operators import FlowWarp
from srtorch.operators.functional import warp_homography
from srtorch.registration import LocalAlignment, align_local, homography_flow, invert_flow


def _texture(rng, h=96, w=128, sigma=1.5, dtype=torch.float32):
    """A smooth random texture on [0.1, 0.9] (band-limited enough for bilinear resampling)."""
    x = gaussian_blur2d(torch.rand(1, 1, h, w, generator=rng, dtype=torch.float64), (11, 11), (sigma, sigma))
    x = (x - x.min()) / (x.max() - x.min())
    return (0.1 + 0.8 * x).to(dtype)


M = 12  # margin cropped off after warping: no frame sees beyond the scene


def _shifted(x, d):
    """``frame(p) = x(p - d)``: the scene point at reference ``p`` is seen at ``p + d``."""
    H = torch.eye(3, dtype=x.dtype)
    H[0, 2], H[1, 2] = -d[0], -d[1]
    return warp_homography(x, H[None])[:, 0]


def _moving_object_pair(rng):
    """A reference and a frame where a 64x80 textured object (rows 32-95, columns 40-119) moves by
    ``d = (4, -3)`` px over a still textured background: ``(ref, frame, d)``, each ``(1, 1, 128, 160)``."""
    bg = _texture(rng, 128, 160)
    obj = _texture(rng, 128, 160, sigma=1.0)
    mask = torch.zeros(1, 1, 128, 160)
    mask[..., 32:96, 40:120] = 1
    ref = bg * (1 - mask) + obj * mask
    d = (4.0, -3.0)  # the object moves, the background does not
    moved_obj, moved_mask = _shifted(obj, d), _shifted(mask, d)
    return ref, bg * (1 - moved_mask) + moved_obj * moved_mask, d


def _crop(x):
    return x[..., M:-M, M:-M]


class TestAlignLocal:
    def test_smoke_shapes(self, rng):
        x = _texture(rng)
        frames = torch.cat([x, _shifted(x, (1.0, 0.5)), _shifted(x, (-0.5, 2.0))])
        al = align_local(frames, 1)
        assert isinstance(al, LocalAlignment)
        assert al.flow_src_ref.shape == (3, 2, 96, 128)
        ty, tx = al.tile_confidence.shape[-2:]
        assert al.tile_offsets.shape == (3, 2, ty, tx) and al.tile_centres.shape == (ty, tx, 2)
        assert al.tile_residual.shape == (3, ty, tx)
        assert torch.equal(al.flow_src_ref[1], torch.zeros(2, 96, 128))
        assert bool((al.tile_confidence[1] == 1).all())
        assert bool(((al.tile_confidence >= 0) & (al.tile_confidence <= 1)).all())
        assert al.confidence_map().shape == (3, 1, 96, 128)
        assert al.flow_ref_src().shape == (3, 2, 96, 128)

    @pytest.mark.parametrize("d", [(3.0, -2.0), (2.3, -1.7), (-5.6, 4.2)])
    def test_translation_recovered(self, rng, d):
        x = _texture(rng, 96 + 2 * M, 128 + 2 * M, dtype=torch.float64)
        frames = _crop(torch.cat([x, _shifted(x, d)]))
        fl = align_local(frames, 0).flow_src_ref[1, :, 6:-6, 6:-6]
        err = (fl - torch.tensor(d, dtype=fl.dtype)[:, None, None]).norm(dim=0)
        # integer shifts ~0.007 px; sub-pixel ones ~0.02 (the frame is itself a bilinear resampling)
        assert float(err.mean()) < 0.03
        assert float(err.max()) < 0.15

    def test_homography_start_and_full_motion(self, rng):
        x = _texture(rng, dtype=torch.float64)
        H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        H[1] = torch.tensor([[0.998, -0.02, 2.4], [0.02, 0.998, -1.3], [0, 0, 1]], dtype=torch.float64)
        H[2] = torch.tensor([[1.01, 0.01, -3.2], [-0.01, 1.0, 0.8], [1e-5, 0, 1]], dtype=torch.float64)
        frames = warp_homography(x, H)[0]  # frame(p) = x(H p); zero where it sees beyond x
        true = homography_flow(torch.linalg.inv(H), (96, 128))
        for start in (H, None):
            fl = align_local(frames, 0, start).flow_src_ref
            err = (fl - true).norm(dim=1)[:, 12:-12, 12:-12]
            assert float(err.mean()) < 0.03, start is None
        # given the true homography on a rigid scene, the field is the homography's
        al = align_local(frames, 0, H)
        assert torch.equal(al.H_ref_src, H)
        assert float((al.flow_src_ref - true).norm(dim=1)[:, 16:-16, 16:-16].max()) < 0.15

    def test_moving_object_found(self, rng):
        ref, frame, d = _moving_object_pair(rng)
        al = align_local(torch.cat([ref, frame]), 0)
        fl = al.flow_src_ref[1]
        inner = fl[:, 52:76, 60:100]  # more than a tile away from the motion boundary
        assert float((inner - torch.tensor(d)[:, None, None]).norm(dim=0).max()) < 0.2
        outer = torch.cat([fl[:, :12].flatten(1), fl[:, -12:].flatten(1)], 1)
        assert float(outer.norm(dim=0).max()) < 0.2

    def test_snap_sharpens_the_motion_boundary(self, rng):
        bg = _texture(rng, 128, 160)
        obj = _texture(rng, 128, 160, sigma=1.0)
        mask = torch.zeros(1, 1, 128, 160)
        mask[..., 32:96, 40:120] = 1
        d = torch.tensor([4.0, -3.0])
        moved_obj, moved_mask = _shifted(obj, d.tolist()), _shifted(mask, d.tolist())
        ref = bg * (1 - mask) + obj * mask
        frame = bg * (1 - moved_mask) + moved_obj * moved_mask
        true = mask[0] * d[:, None, None]  # (2, h, w): the object moves, the background does not
        # the band within 8 px of the boundary, where background stays visible in the frame
        near = (F.max_pool2d(mask, 17, 1, 8) - (-F.max_pool2d(-mask, 17, 1, 8)))[0, 0] > 0
        near &= (mask[0, 0] > 0) | (moved_mask[0, 0] == 0)
        errs = []
        for snap in (None, 0.25):
            fl = align_local(torch.cat([ref, frame]), 0, snap=snap).flow_src_ref[1]
            errs.append(float((fl - true).norm(dim=0)[near].mean()))
        assert errs[1] < 0.8 * errs[0], errs

    def test_batched_matches_unbatched_and_deterministic(self, rng):
        x = _texture(rng)
        b1 = torch.cat([x, _shifted(x, (1.5, 0.0)), _shifted(x, (0.0, -2.0))])
        b2 = torch.cat([_shifted(x, (0.7, 0.7)), x, _shifted(x, (-1.0, 1.0))])
        both = align_local(torch.stack([b1, b2]), 0)
        one = align_local(b2, 0)
        assert both.flow_src_ref.shape == (2, 3, 2, 96, 128)
        torch.testing.assert_close(both.flow_src_ref[1], one.flow_src_ref, rtol=0, atol=1e-5)
        again = align_local(b2, 0)
        assert torch.equal(one.flow_src_ref, again.flow_src_ref)
        assert torch.equal(one.tile_confidence, again.tile_confidence)

    def test_chunks_equal_whole(self, rng):
        x = _texture(rng)
        frames = torch.cat([x, _shifted(x, (1.5, 0.3)), _shifted(x, (0.2, -2.0)), _shifted(x, (-1, 1))])
        whole = align_local(frames, 0)
        chunked = align_local(frames, 0, max_pixels=1)  # one frame per chunk
        torch.testing.assert_close(chunked.flow_src_ref, whole.flow_src_ref, rtol=0, atol=1e-5)

    @pytest.mark.parametrize("snap", [None, 0.25])
    def test_concurrent_frames_equal_one_thread(self, rng, snap):
        # workers=None at several threads on the CPU: frames aligned concurrently, one thread each: the
        # 1-thread result bit for bit (with a homography start, several bursts, snap)
        x = torch.cat([_texture(rng), _texture(rng), _texture(rng)], dim=1)
        frames = torch.cat([x, _shifted(x, (1.5, 0.3)), _shifted(x, (0.2, -2.0)), _shifted(x, (-1, 1))])
        burst = torch.stack([frames, frames.flip(0)])
        H = torch.eye(3).repeat(2, 4, 1, 1)
        H[:, 1, 0, 2], H[:, 2, 1, 1] = 1.4, 1.001
        threads = torch.get_num_threads()
        try:
            torch.set_num_threads(1)
            one = align_local(burst, 0, H_ref_src=H, snap=snap)
            torch.set_num_threads(3)
            many = align_local(burst, 0, H_ref_src=H, snap=snap, workers=None)
            assert torch.get_num_threads() == 3  # restored
        finally:
            torch.set_num_threads(threads)
        for name in ("flow_src_ref", "tile_offsets", "tile_confidence", "tile_residual"):
            assert torch.equal(getattr(one, name), getattr(many, name)), name

    def test_workers_option(self, rng):
        x = _texture(rng)
        frames = torch.cat([x, _shifted(x, (1.5, 0.3)), _shifted(x, (0.2, -2.0))])
        threads = torch.get_num_threads()
        try:
            torch.set_num_threads(1)
            one = align_local(frames, 0, workers=1)
            two = align_local(frames, 0, workers=2)  # concurrent at one thread each: the same
        finally:
            torch.set_num_threads(threads)
        assert torch.equal(one.flow_src_ref, two.flow_src_ref)
        with pytest.raises(ValueError, match="workers"):
            align_local(frames, 0, workers=0)

    def test_dtype_follows_input(self, rng):
        x = _texture(rng, dtype=torch.float64)
        al = align_local(torch.cat([x, _shifted(x, (1.0, 1.0))]), 0)
        assert al.flow_src_ref.dtype == torch.float64

    def test_flow_ref_src_predicts_the_frame(self, rng):
        # warping the reference by the inverse field (FlowWarp) reproduces the frame
        x = _texture(rng, dtype=torch.float64)
        H = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
        H[1] = torch.tensor([[0.999, -0.015, 1.7], [0.015, 0.999, -2.2], [0, 0, 1]], dtype=torch.float64)
        frames = warp_homography(x, H)[0]
        al = align_local(frames, 0, H)
        pred = FlowWarp(al.flow_ref_src(), (96, 128)).A(x)[0]
        err = (pred[1] - frames[1]).abs()[:, 16:-16, 16:-16]
        assert float(err.mean()) < 2e-3 and float(err.max()) < 0.02

    @pytest.mark.parametrize(
        ("kwargs", "exc", "match"),
        [
            ({"frames": torch.rand(1, 1, 32, 32)}, ValueError, "at least 2 frames"),
            ({"frames": torch.rand(2, 32, 32)}, ShapeError, r"\(N, C, h, w\)"),
            ({"reference": 5}, ValueError, "reference must be a frame index"),
            ({"H_ref_src": torch.eye(3).repeat(3, 1, 1)}, ShapeError, "N = 2"),
            ({"tile": 7}, ValueError, "even size"),
            ({"radius": (1, 2)}, ValueError, "one per level"),
            ({"prior": -1.0}, ValueError, "prior must be > 0"),
        ],
    )
    def test_exception(self, kwargs, exc, match):
        args = {"frames": torch.rand(2, 1, 32, 32), "reference": 0, **kwargs}
        with pytest.raises(exc, match=match):
            align_local(**args)

    def test_nan_refused(self):
        f = torch.rand(2, 1, 32, 32)
        f[1, 0, 3, 3] = float("nan")
        with pytest.raises(ValueError, match="NaN"):
            align_local(f, 0)

    @pytest.mark.cuda
    def test_cuda_matches_cpu(self, rng):
        x = _texture(rng)
        frames = torch.cat([x, _shifted(x, (2.3, -1.7))])
        cpu = align_local(frames, 0).flow_src_ref
        gpu = align_local(frames.cuda(), 0).flow_src_ref
        assert gpu.device.type == "cuda"
        torch.testing.assert_close(gpu.cpu(), cpu, rtol=0, atol=1e-3)


def _aliased_rigid_burst(rng, n=6, h=72, w=96):
    """Rigid burst of an aliased scene: a fine HR texture shifted sub-pixel, area-downsampled x2, noise 0.01.

    Returns the frames ``(n, 1, h, w)`` and their true ``H_ref_src`` (translations in LR px).
    """
    m = 12
    hr = _texture(rng, 2 * (h + 2 * m), 2 * (w + 2 * m), sigma=0.7, dtype=torch.float64)
    frames, Hs = [], []
    for k in range(n):
        d = (
            (torch.rand(2, generator=rng, dtype=torch.float64) * 4 - 2)
            if k
            else torch.zeros(2, dtype=torch.float64)
        )
        f = F.avg_pool2d(_shifted(hr, (2 * d).tolist()), 2)[..., m:-m, m:-m]
        frames.append(f + 0.01 * torch.randn(f.shape, generator=rng, dtype=torch.float64))
        H = torch.eye(3, dtype=torch.float64)
        H[0, 2], H[1, 2] = -d[0], -d[1]
        Hs.append(H)
    return torch.cat(frames).float(), torch.stack(Hs).float()


class TestFallback:
    """``fallback``: the homography wherever a tile's local offset does not clearly predict better."""

    def test_rigid_burst_is_the_homography(self, rng):
        frames, H = _aliased_rigid_burst(rng)
        true = homography_flow(torch.linalg.inv(H), frames.shape[-2:])
        plain = align_local(frames, 0, H)
        fb = align_local(frames, 0, H, fallback=0.5)
        assert plain.tile_local is None
        assert fb.tile_local.shape == fb.tile_confidence.shape and fb.tile_local.dtype == torch.bool
        assert not bool(fb.tile_local.any())  # every tile falls back
        dev_plain = (plain.flow_src_ref - true).norm(dim=1)
        dev_fb = (fb.flow_src_ref - true).norm(dim=1)
        assert float(dev_plain.max()) > 0.05  # without it the tiles wander (noise and aliasing)
        assert float(dev_fb.max()) < 1e-4  # with it the field is the homography's
        assert not bool(fb.tile_local[0].any())  # the reference keeps a zero field

    def test_shift_threshold_alone(self, rng):
        frames, H = _aliased_rigid_burst(rng)
        # fallback=0: any drop keeps an offset, but offsets below fallback_shift never survive
        al = align_local(frames, 0, H, fallback=0.0, fallback_shift=0.15)
        d = -H[:, :2, 2]  # the translations: the homography's displacement on the reference grid
        resid = (al.tile_offsets - d[:, :, None, None]).norm(dim=1)  # offsets to the homography
        assert bool((resid[al.tile_local] >= 0.15 - 1e-5).all())
        assert float(resid[~al.tile_local].max()) < 1e-5
        anyd = align_local(frames, 0, H, fallback=0.0, fallback_shift=0.0)
        assert int(anyd.tile_local.sum()) > int(al.tile_local.sum())

    def test_moving_object_kept(self, rng):
        ref, frame, d = _moving_object_pair(rng)
        plain = align_local(torch.cat([ref, frame]), 0)
        al = align_local(torch.cat([ref, frame]), 0, fallback=0.5)
        fl = al.flow_src_ref[1]
        inner = fl[:, 52:76, 60:100]  # more than a tile inside the object: its motion is kept
        assert float((inner - torch.tensor(d)[:, None, None]).norm(dim=0).max()) < 0.2
        torch.testing.assert_close(inner, plain.flow_src_ref[1][:, 52:76, 60:100])
        # the static background, which the plain field contaminates near the object, is exactly still
        outer = torch.cat([fl[:, :12].flatten(1), fl[:, -12:].flatten(1)], 1)
        assert float(outer.abs().max()) == 0.0
        c = al.tile_centres
        on_obj = (c[..., 0] > 48) & (c[..., 0] < 112) & (c[..., 1] > 40) & (c[..., 1] < 88)
        assert bool(al.tile_local[1][on_obj].all())
        far = (c[..., 1] < 16) | (c[..., 1] > 112)
        assert not bool(al.tile_local[1][far].any())

    def test_batched_chunked_dtype(self, rng):
        frames, H = _aliased_rigid_burst(rng, n=4, h=48, w=64)
        x = _texture(rng, 48, 64)
        moving = torch.cat([x, _shifted(x, (2.5, -1.0)), _shifted(x, (0.0, 1.5)), _shifted(x, (-1.0, 0.0))])
        both = align_local(torch.stack([frames, moving]), 0, fallback=0.5)
        one = align_local(moving, 0, fallback=0.5)
        assert both.tile_local.shape == (2, *one.tile_local.shape)
        torch.testing.assert_close(both.flow_src_ref[1], one.flow_src_ref, rtol=0, atol=1e-5)
        chunked = align_local(moving, 0, fallback=0.5, max_pixels=1)
        assert torch.equal(chunked.tile_local, one.tile_local)
        f64 = align_local(moving.double(), 0, fallback=0.5)
        assert f64.flow_src_ref.dtype == torch.float64
        # a global translation with no homography given: every tile moves, every tile is kept
        assert bool(one.tile_local[1:].float().mean() > 0.9)

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"fallback": 1.0}, "fallback must be"),
            ({"fallback": -0.1}, "fallback must be"),
            ({"fallback": 0.5, "fallback_shift": -1}, "fallback_shift"),
        ],
    )
    def test_exception(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            align_local(torch.rand(2, 1, 32, 32), 0, **kwargs)

    @pytest.mark.cuda
    def test_cuda_matches_cpu(self, rng):
        x = _texture(rng)
        frames = torch.cat([x, _shifted(x, (2.3, -1.7)), x])
        cpu = align_local(frames, 0, fallback=0.5)
        gpu = align_local(frames.cuda(), 0, fallback=0.5)
        assert gpu.tile_local.device.type == "cuda"
        assert torch.equal(gpu.tile_local.cpu(), cpu.tile_local)
        torch.testing.assert_close(gpu.flow_src_ref.cpu(), cpu.flow_src_ref, rtol=0, atol=1e-3)


class TestInvertFlow:
    def test_translation_exact(self):
        f = torch.zeros(2, 2, 5, 7, dtype=torch.float64)
        f[1, 0], f[1, 1] = 1.25, -0.5
        g = invert_flow(f)
        assert torch.equal(g, -f)

    def test_homography_inverse(self):
        H = torch.tensor([[1.01, 0.02, 1.5], [-0.02, 0.99, -0.7], [0, 0, 1]], dtype=torch.float64)
        f = homography_flow(torch.linalg.inv(H), (40, 50))  # reference grid -> frame
        g = invert_flow(f, iters=10)
        torch.testing.assert_close(
            g[..., 3:-3, 3:-3], homography_flow(H, (40, 50))[..., 3:-3, 3:-3], atol=1e-6, rtol=0
        )

    def test_exception(self):
        with pytest.raises(ShapeError, match=r"\(\.\.\., 2, h, w\)"):
            invert_flow(torch.zeros(3, 5, 5))


def test_homography_flow_direction():
    H = torch.eye(3)
    H[0, 2], H[1, 2] = 2.0, -1.0
    f = homography_flow(H, (3, 4))
    assert torch.equal(f[0], torch.full((3, 4), 2.0)) and torch.equal(f[1], torch.full((3, 4), -1.0))
    # the frame warped by H reads the reference at q + f(q)
    x = F.pad(torch.arange(12.0).reshape(1, 1, 3, 4), (0, 0, 0, 0))
    assert torch.equal(warp_homography(x, H[None])[0, 0, 0, 1, :2], x[0, 0, 0, 2:])


class TestFastPaths:
    """The block-sum, upsampling and separable shortcuts equal the general formulas they replace."""

    def test_tile_sum_blocks_equal_pooling(self, rng):
        from srtorch.registration.local import _tile_count, _tile_sum

        (ty, hp), (tx, wp) = _tile_count(50, 16, 8), _tile_count(70, 16, 8)
        x = torch.rand(3, hp, wp, generator=rng, dtype=torch.float64)
        ref = F.avg_pool2d(x[:, None], 16, 8)[:, 0] * 256
        got = _tile_sum(x, 16, 8)
        assert got.shape == (3, ty, tx)
        torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)

    @pytest.mark.parametrize(("T", "ty", "tx"), [(16, 5, 7), (8, 1, 4), (32, 3, 1)])
    def test_offsets_dense_upsampling_equals_centre_interpolation(self, rng, T, ty, tx):
        from srtorch.registration.local import _offsets_dense

        S = T // 2
        U = torch.randn(2, 2, ty, tx, generator=rng, dtype=torch.float64)
        size = ((ty + 1) * S, (tx + 1) * S)
        got = _offsets_dense(U, T, S, size)
        # the definition: tile centres at j S + (T - 1) / 2, bilinear between them, replicated beyond
        ix = ((torch.arange(size[1], dtype=torch.float64) - (T - 1) / 2) / S).clamp(0, tx - 1)
        iy = ((torch.arange(size[0], dtype=torch.float64) - (T - 1) / 2) / S).clamp(0, ty - 1)
        x0, y0 = ix.floor().long(), iy.floor().long()
        x1, y1 = (x0 + 1).clamp(max=tx - 1), (y0 + 1).clamp(max=ty - 1)
        ax, ay = ix - x0, iy - y0
        top = U[..., y0, :][..., x0] * (1 - ax) + U[..., y0, :][..., x1] * ax
        bot = U[..., y1, :][..., x0] * (1 - ax) + U[..., y1, :][..., x1] * ax
        ref = top * (1 - ay[:, None]) + bot * ay[:, None]
        torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)

    def test_homography_flow_equals_pointwise(self, rng):
        from srtorch.registration.local import _apply_h, _pixel_grid

        noise = torch.randn(3, 3, 3, generator=rng, dtype=torch.float64)
        H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1) + 1e-3 * noise
        H[:, 2, :2] *= 1e-2
        p = _pixel_grid((9, 13), torch.float64, H.device)
        torch.testing.assert_close(homography_flow(H, (9, 13)), _apply_h(H, p) - p, rtol=1e-12, atol=1e-12)

    @pytest.mark.cuda
    def test_fast_paths_cuda(self, rng):
        from srtorch.registration.local import _offsets_dense, _tile_sum

        x = torch.rand(2, 48, 64, generator=rng)
        torch.testing.assert_close(
            _tile_sum(x.cuda(), 16, 8).cpu(), _tile_sum(x, 16, 8), rtol=1e-5, atol=1e-4
        )
        U = torch.randn(2, 2, 5, 7, generator=rng)
        torch.testing.assert_close(
            _offsets_dense(U.cuda(), 16, 8, (48, 64)).cpu(), _offsets_dense(U, 16, 8, (48, 64))
        )
        H = torch.eye(3)
        H[0, 2], H[2, 0] = 0.5, 1e-4
        torch.testing.assert_close(homography_flow(H.cuda(), (7, 9)).cpu(), homography_flow(H, (7, 9)))
