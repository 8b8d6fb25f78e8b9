"""Tests of srtorch.features: structure tensor, Harris, CIFT, NMS, detector front door."""

from __future__ import annotations

import kornia
import pytest
import torch
from kornia.filters import gaussian_blur2d

from srtorch.core.checks import ShapeError
from srtorch.features import (
    CIFT,
    Harris,
    cift_response,
    contrast_stretch,
    detect_keypoints,
    harris_response,
    harris_stack,
    illumination_normalize,
    nms,
    normalize_intensity,
    structure_tensor,
)


def _texture(rng, b=1, h=48, w=56, sigma=1.5):
    return gaussian_blur2d(torch.rand(b, 1, h, w, generator=rng), (7, 7), (sigma, sigma))


class TestStructureTensor:
    def test_smoke(self, rng):
        axx, axy, ayy = structure_tensor(_texture(rng, b=2))
        assert axx.shape == axy.shape == ayy.shape == (2, 1, 48, 56)
        assert bool((axx >= 0).all()) and bool((ayy >= 0).all())
        assert bool((axx * ayy - axy**2 >= -1e-7).all())  # positive semi-definite

    def test_dtype_follows_input(self, rng):
        x = _texture(rng).double()
        assert structure_tensor(x)[0].dtype == torch.float64

    def test_exception(self):
        with pytest.raises(ShapeError, match=r"\(B, C, H, W\)"):
            structure_tensor(torch.zeros(3, 8, 8))
        with pytest.raises(ValueError, match="odd"):
            structure_tensor(torch.zeros(1, 1, 8, 8), window=4)


class TestHarris:
    def test_matches_kornia(self, rng):
        x = _texture(rng, b=2)
        ours = harris_response(x, k=0.04)
        ref = kornia.feature.harris_response(x, k=0.04)
        torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-9)

    def test_module(self, rng):
        x = _texture(rng)
        torch.testing.assert_close(Harris()(x), harris_response(x))

    def test_gain_scales_by_a4(self, rng):
        x = _texture(rng).double()
        torch.testing.assert_close(harris_response(0.5 * x + 0.3), 0.5**4 * harris_response(x))


class TestHarrisStack:
    """The fused strip kernels (CIFT's CPU path) against the plain per-image Harris."""

    @pytest.mark.parametrize(
        ("h", "w", "tile", "block"),
        [(48, 56, 16, 32), (37, 29, 8, 16), (7, 9, 16, 32), (20, 70, 64, 8), (17, 11, 1, 4), (31, 13, 3, 8)],
    )
    def test_equals_harris_of_each_stretch(self, rng, h, w, tile, block):
        x = torch.rand(2, 1, h, w, generator=rng, dtype=torch.float64)
        c = torch.linspace(0, 1, 5, dtype=torch.float64)
        ref = harris_response(contrast_stretch(x, c, 50.0).reshape(10, 1, h, w)).reshape(2, 5, h, w)
        torch.testing.assert_close(
            harris_stack(x, c, 50.0, tile=tile, block=block), ref, rtol=1e-10, atol=1e-14
        )
        torch.testing.assert_close(harris_stack(x, tile=tile, block=block), harris_response(x))

    @pytest.mark.parametrize("h", [61, 8, 300])
    def test_threads_share_strips_same_numbers(self, rng, h):
        # with several torch threads the strips are shared out to Python threads: same numbers
        # as one thread, any grad / inference mode of the caller, thread count restored
        x = torch.rand(1, 1, h, 40, generator=rng, dtype=torch.float64)
        c = torch.linspace(0, 1, 4, dtype=torch.float64)
        before = torch.get_num_threads()
        try:
            torch.set_num_threads(1)
            one = harris_stack(x, c, 50.0, tile=8)
            torch.set_num_threads(3)
            torch.testing.assert_close(harris_stack(x, c, 50.0, tile=8), one, rtol=0, atol=0)
            assert torch.get_num_threads() == 3
            with torch.inference_mode():
                torch.testing.assert_close(harris_stack(x, c, 50.0, tile=8), one, rtol=0, atol=0)
            xg = x.clone().requires_grad_(True)
            torch.testing.assert_close(harris_stack(xg, c, 50.0, tile=8), one, rtol=0, atol=0)
        finally:
            torch.set_num_threads(before)

    def test_fused_reductions_over_centres(self, rng):
        from srtorch.features.harris import _harris_stack

        x = torch.rand(2, 1, 50, 33, generator=rng, dtype=torch.float64)
        c = torch.linspace(0, 1, 6, dtype=torch.float64)
        wts = torch.rand(6, generator=rng, dtype=torch.float64)
        before = torch.get_num_threads()
        try:
            for nt in (1, 2):
                torch.set_num_threads(nt)
                for h in (50, 5):  # strips, and the small-image fallback
                    sig, area, rmax = _harris_stack(x[..., :h, :], c, 50.0, tile=8, weights=wts)
                    torch.testing.assert_close(area, torch.einsum("bmhw,m->bhw", sig, wts)[:, None])
                    torch.testing.assert_close(rmax, sig.amax(dim=1, keepdim=True), rtol=0, atol=0)
        finally:
            torch.set_num_threads(before)

    def test_small_image_fallback_and_float32(self, rng):
        x = torch.rand(1, 1, 5, 6, generator=rng)
        c = torch.linspace(0, 1, 3)
        ref = harris_response(contrast_stretch(x, c, 20.0).reshape(3, 1, 5, 6)).reshape(1, 3, 5, 6)
        torch.testing.assert_close(harris_stack(x, c, 20.0), ref)
        assert harris_stack(_texture(rng)).dtype == torch.float32

    def test_exception(self):
        with pytest.raises(ShapeError):
            harris_stack(torch.zeros(1, 2, 8, 8))
        with pytest.raises(ValueError, match="odd"):
            harris_stack(torch.zeros(1, 1, 8, 8), window=6)


class TestCIFT:
    def test_strips_equal_batched(self, rng):
        x = _texture(rng, b=2)
        a = cift_response(x, impl="strips")
        b = cift_response(x, impl="batched")
        for name in ("signature", "r_area", "r_max"):
            ta, tb = getattr(a, name), getattr(b, name)
            torch.testing.assert_close(ta, tb, rtol=1e-4, atol=1e-6 * float(tb.abs().max()))
        with pytest.raises(ValueError, match="impl"):
            cift_response(x, impl="bogus")

    def test_shapes(self, rng):
        out = cift_response(_texture(rng, b=2), centres=7)
        assert out.signature.shape == (2, 7, 48, 56)
        assert out.r_area.shape == out.r_max.shape == (2, 1, 48, 56)
        assert out.centres.shape == (7,)

    def test_burst_shapes(self, rng):
        x = _texture(rng, b=6).view(2, 3, 1, 48, 56)
        out = cift_response(x, centres=5)
        assert out.signature.shape == (2, 3, 5, 48, 56)
        assert out.r_area.shape == (2, 3, 1, 48, 56)
        flat = cift_response(x.flatten(0, 1), centres=5)
        torch.testing.assert_close(out.r_area.flatten(0, 1), flat.r_area)

    def test_batched_equals_one_centre_at_a_time(self, rng):
        x = _texture(rng)
        c = torch.linspace(0, 1, 6)
        out = cift_response(x, centres=c, gamma=50.0)
        xn = normalize_intensity(x)
        for j, cj in enumerate(c):
            r = harris_response(contrast_stretch(xn, cj.view(1), 50.0))
            torch.testing.assert_close(out.signature[:, j : j + 1], r)
        torch.testing.assert_close(out.r_area, torch.trapezoid(out.signature, x=c, dim=1).unsqueeze(1))
        torch.testing.assert_close(out.r_max, out.signature.amax(1, keepdim=True))

    def test_module_and_buffer(self, rng):
        layer = CIFT(num_centres=5, gamma=30.0)
        assert "centres" in dict(layer.named_buffers())
        x = _texture(rng)
        torch.testing.assert_close(layer(x).r_area, cift_response(x, centres=5, gamma=30.0).r_area)

    def test_fig12_white_patch_dimmed(self):
        """Dissertation Fig. 12: a white patch dimmed from 1 to 0; Harris collapses, CIFT holds."""
        vs = [1.0, 0.5, 0.25, 0.1]
        img = torch.zeros(len(vs), 1, 32, 32)
        for i, v in enumerate(vs):
            img[i, 0, 12:, 12:] = v
        h = harris_response(img)[:, 0, 12, 12]
        out = cift_response(img, normalization="none")  # the image as given, as in the figure
        ra, rm = out.r_area[:, 0, 12, 12], out.r_max[:, 0, 12, 12]
        # Harris falls as v^4
        torch.testing.assert_close(h / h[0], torch.tensor(vs) ** 4, rtol=1e-3, atol=1e-9)
        assert float(h[3] / h[0]) < 1e-3
        # R_max is flat down to v = 0.25 and still half at v = 0.1; R_area falls roughly linearly
        assert float(rm[2] / rm[0]) > 0.9 and float(rm[3] / rm[0]) > 0.4
        assert float(ra[2] / ra[0]) > 0.15 and float(ra[3] / ra[0]) > 0.02
        assert bool((ra[1:] / ra[0] > 5 * h[1:] / h[0]).all())

    @pytest.mark.parametrize("method", ["cift_area", "cift_max", "harris"])
    @pytest.mark.parametrize("a,b", [(0.37, 0.21), (3.0, -1.0)])
    def test_affine_intensity_invariance(self, rng, method, a, b):
        """a*I + b (a > 0) leaves the keypoints unchanged: min-max normalisation for CIFT,
        the relative NMS threshold for Harris (its response scales by a^4)."""
        x = _texture(rng, h=64, w=64).double()
        k0 = detect_keypoints(x, method)[0]
        k1 = detect_keypoints(a * x + b, method)[0]
        assert len(k0) > 10
        torch.testing.assert_close(k0.points, k1.points)

    def test_not_invariant_without_normalisation(self, rng):
        x = _texture(rng, h=64, w=64).double()
        k0 = detect_keypoints(x, "cift_area", normalization="none")[0]
        k1 = detect_keypoints(0.2 * x, "cift_area", normalization="none")[0]
        assert len(k0) != len(k1) or not torch.equal(k0.points, k1.points)

    def test_gradcheck(self, rng):
        x = _texture(rng, h=12, w=12).double().requires_grad_(True)

        def f(t):
            return cift_response(t, centres=4, gamma=10.0).r_area

        assert torch.autograd.gradcheck(f, (x,), eps=1e-6, atol=1e-5)

    def test_mask_normalisation(self, rng):
        x = _texture(rng)
        m = torch.zeros(48, 56, dtype=torch.bool)
        m[10:30, 10:40] = True
        xn = normalize_intensity(x, "minmax", mask=m)
        assert abs(float(xn[0, 0][m].min())) < 1e-6 and abs(float(xn[0, 0][m].max()) - 1) < 1e-6

    def test_exception(self):
        with pytest.raises(ShapeError):
            cift_response(torch.zeros(1, 3, 8, 8))
        with pytest.raises(ValueError, match="unknown normalization"):
            cift_response(torch.zeros(1, 1, 8, 8), normalization="bogus")


class TestIlluminationNormalize:
    def test_range_and_gain_invariance(self, rng):
        x = _texture(rng)
        c = torch.linspace(0, 1, 11)
        sig = cift_response(x, centres=c).signature
        out = illumination_normalize(x, sig, c)
        assert out.shape == x.shape and float(out.min()) >= 0 and float(out.max()) <= 1
        sig2 = cift_response(0.5 * x + 0.1, centres=c).signature
        out2 = illumination_normalize(0.5 * x + 0.1, sig2, c)
        torch.testing.assert_close(out, out2, atol=1e-4, rtol=1e-3)

    def test_point_signature(self, rng):
        x = _texture(rng)
        c = torch.linspace(0, 1, 11)
        sig = cift_response(x, centres=c).signature[:, :, 20:21, 20:21]
        assert illumination_normalize(x, sig, c).shape == (1, 1, 48, 56)


class TestNMS:
    def test_threshold_and_local_max(self):
        r = torch.zeros(1, 1, 12, 12)
        r[0, 0, 5, 5], r[0, 0, 5, 6], r[0, 0, 8, 3], r[0, 0, 2, 9] = 1.0, 0.5, 0.3, 0.01
        kp = nms(r, threshold_rel=0.02, border=1)[0]
        assert kp.points.tolist() == [[5.0, 5.0], [3.0, 8.0]]  # (x, y); 0.5 is not a local max
        torch.testing.assert_close(kp.scores, torch.tensor([1.0, 0.3]))

    def test_top_n_and_mask(self):
        r = torch.zeros(1, 1, 12, 12)
        r[0, 0, 5, 5], r[0, 0, 8, 3], r[0, 0, 2, 9] = 1.0, 0.3, 0.2
        assert nms(r, top_n=2, border=1)[0].points.tolist() == [[5.0, 5.0], [3.0, 8.0]]
        m = torch.ones(12, 12, dtype=torch.bool)
        m[5, 5] = False
        kp = nms(r, mask=m, border=1)[0]
        assert [5.0, 5.0] not in kp.points.tolist() and len(kp) == 2

    def test_border(self):
        r = torch.zeros(1, 1, 12, 12)
        r[0, 0, 1, 1] = 1.0
        assert len(nms(r, border=3)[0]) == 0

    def test_exception(self):
        with pytest.raises(ShapeError):
            nms(torch.zeros(1, 2, 8, 8))
        with pytest.raises(ValueError, match="top_n"):
            nms(torch.zeros(1, 1, 8, 8), top_n=0)
        with pytest.raises(ShapeError, match="mask"):
            nms(torch.zeros(1, 1, 8, 8), mask=torch.ones(7, 8))


class TestDetect:
    def test_rgb_and_methods(self, rng):
        x = torch.rand(1, 3, 32, 32, generator=rng)
        for m in ("harris", "cift", "cift_area", "cift_max"):
            kp = detect_keypoints(x, m, top_n=5)[0]
            assert kp.points.shape == (5, 2)

    def test_exception(self):
        with pytest.raises(ValueError, match="unknown detector 'sift'; choose one of"):
            detect_keypoints(torch.zeros(1, 1, 8, 8), "sift")
        with pytest.raises(ValueError, match="NaN"):
            detect_keypoints(torch.full((1, 1, 8, 8), float("nan")), "harris")


@pytest.mark.cuda
def test_cuda_cift():
    x = torch.rand(2, 1, 64, 64, device="cuda")
    out = cift_response(x)
    assert out.r_area.device.type == "cuda"
    ref = cift_response(x.cpu())
    torch.testing.assert_close(out.r_area.cpu(), ref.r_area, rtol=1e-4, atol=1e-6)
    assert len(detect_keypoints(x, "cift_area")[0]) > 0
