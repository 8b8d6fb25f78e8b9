"""Tests of the residual-interpolation family (RI kiku2013, MLRI kiku2014, ARI monno2015)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from srtorch.demosaic import demosaic, mosaic
from srtorch.demosaic._common import masks_for
from srtorch.demosaic._residual import box_sum, masked_guided_filter
from srtorch.demosaic.kiku2013 import red_blue_residual

RESIDUAL = ["kiku2013", "kiku2014", "monno2015"]
TRANSPOSED = {"RGGB": "RGGB", "BGGR": "BGGR", "GRBG": "GBRG", "GBRG": "GRBG"}


def _smooth_image(rng, b=1, h=24, w=28):
    x = torch.rand(b, 3, h // 4 + 1, w // 4 + 1, generator=rng, dtype=torch.float64)
    return F.interpolate(x, size=(h, w), mode="bicubic", align_corners=False).clamp(0.05, 0.95)


def test_box_sum_matches_convolution(rng):
    x = torch.rand(2, 3, 9, 13, generator=rng, dtype=torch.float64)
    for rx, ry in [(0, 0), (2, 1), (4, 0), (0, 3), (7, 6)]:
        k = torch.ones(3, 1, 2 * ry + 1, 2 * rx + 1, dtype=torch.float64)
        ref = F.conv2d(x, k, padding=(ry, rx), groups=3)  # zero padding: windows clipped to the image
        torch.testing.assert_close(box_sum(x, rx, ry), ref, atol=1e-12, rtol=0)


def test_guided_filter_matches_kornia_without_mask(rng):
    # with every pixel a sample, the masked guided filter is He et al.'s guided filter (kornia):
    # equal away from the border (kornia reflects at the border, srtorch clips the windows)
    from kornia.filters import guided_blur

    I = torch.rand(1, 1, 20, 22, generator=rng, dtype=torch.float64)
    p = 0.7 * I + 0.1 * torch.rand(1, 1, 20, 22, generator=rng, dtype=torch.float64)
    eps = 1e-3
    ours = masked_guided_filter(I, p, torch.ones_like(I), 2, 2, eps=eps, floor=False)
    theirs = guided_blur(I, p, 5, eps)
    torch.testing.assert_close(ours[..., 4:-4, 4:-4], theirs[..., 4:-4, 4:-4], atol=1e-10, rtol=0)


@pytest.mark.parametrize("kind", ["ri", "mlri"])
@pytest.mark.parametrize("weighted", [False, True])
def test_red_blue_exact_for_a_linear_colour_model(kind, weighted, rng):
    # R = 0.6 G + 0.2, B = 1.3 G - 0.1 everywhere: the local fits recover the model, the residuals
    # vanish, and red and blue come out exactly from the true green (RI's premise).
    g = _smooth_image(rng)[:, 1:2]
    x = torch.cat([0.6 * g + 0.2, g, 1.3 * g - 0.1], dim=1)
    z = mosaic(x, "GBRG")
    out = red_blue_residual(z, g, "GBRG", kind, weighted=weighted)
    torch.testing.assert_close(out, x, atol=1e-8, rtol=0)


@pytest.mark.parametrize("pattern", ["RGGB", "GRBG"])
@pytest.mark.parametrize("method", RESIDUAL)
def test_transpose_symmetry(method, pattern, rng):
    # rows and columns are treated alike: demosaicking the transposed mosaic (transposed pattern)
    # gives the transposed image
    x = torch.rand(1, 3, 11, 14, generator=rng, dtype=torch.float64)
    opts = {"n_iter": 3} if method == "monno2015" else {}
    z = mosaic(x, pattern)
    out = demosaic(z, pattern, method=method, **opts)
    out_t = demosaic(z.transpose(-1, -2).contiguous(), TRANSPOSED[pattern], method=method, **opts)
    torch.testing.assert_close(out_t.transpose(-1, -2), out, atol=1e-9, rtol=0)


@pytest.mark.parametrize("method", RESIDUAL)
def test_beats_linear_methods_on_a_real_crop(method, data_dir):
    import cv2
    import numpy as np

    im = cv2.imread(str(data_dir / "kodak24" / "kodim19.png"))[:, :, ::-1]
    x = torch.from_numpy(np.ascontiguousarray(im[200:264, 150:214]) / 255.0).permute(2, 0, 1)[None]
    z = mosaic(x)
    err = {
        m: float(((demosaic(z, method=m) - x)[..., 4:-4, 4:-4] ** 2).mean()) for m in ["malvar2004", method]
    }
    assert err[method] < err["malvar2004"]


def test_ari_iterations_and_pocs_init(rng):
    x = _smooth_image(rng, b=2, h=16, w=18)
    z = mosaic(x, "BGGR")
    one = demosaic(z, "BGGR", method="monno2015", n_iter=1)
    more = demosaic(z, "BGGR", method="monno2015", n_iter=4)
    assert not torch.equal(one, more)  # the adaptive selection sees the later iterations
    m = masks_for(z, "BGGR") > 0
    pocs = demosaic(z, "BGGR", method="gevrekci2009", init="monno2015")
    torch.testing.assert_close(pocs[:, 1], demosaic(z, "BGGR", method="monno2015")[:, 1])  # green kept
    torch.testing.assert_close(pocs[m.expand_as(pocs)], x[m.expand_as(x)], atol=1e-12, rtol=0)


def test_ari_float32_matches_float64_on_flat_regions(data_dir):
    # ARI has no variance floor: in float32 the window statistics of flat 8-bit regions are
    # rounding noise (kodim15 fell to 28 dB); it computes in float64 and returns the input's dtype
    import cv2
    import numpy as np

    im = cv2.imread(str(data_dir / "kodak24" / "kodim15.png"))[:, :, ::-1]
    x = torch.from_numpy(np.ascontiguousarray(im[20:84, 70:134]) / 255.0).permute(2, 0, 1)[None]
    z = mosaic(x)
    out32 = demosaic(z.float(), method="monno2015", n_iter=4)
    assert out32.dtype == torch.float32
    torch.testing.assert_close(out32.double(), demosaic(z, method="monno2015", n_iter=4), atol=1e-5, rtol=0)


def test_default_directional_smoothing_is_flat():
    # the authors' Kodak setting sigma = 1e8: the one-sided smoothing is the plain 5-pixel mean
    from srtorch.demosaic.kiku2013 import SIGMA, _one_sided

    x = torch.rand(2, 1, 9, 13, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    xp = torch.nn.functional.pad(x, (4, 4, 0, 0), mode="reflect")
    want = sum(xp[..., 4 + k : 4 + k + 13] for k in range(5)) / 5
    torch.testing.assert_close(_one_sided(x, SIGMA, 1, -1), want, atol=1e-12, rtol=0)
    assert SIGMA == 1e8


@pytest.mark.parametrize("method", ["kiku2013", "kiku2014"])
def test_sigma_option(method):
    from srtorch.demosaic import demosaic

    z = torch.rand(1, 1, 16, 18, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    flat = demosaic(z, "RGGB", method=method)
    torch.testing.assert_close(demosaic(z, "RGGB", method=method, sigma=1e8), flat, atol=0, rtol=0)
    assert not torch.allclose(demosaic(z, "RGGB", method=method, sigma=1.0), flat)


@pytest.mark.parametrize("shape", [(11, 14), (12, 13), (9, 9)])
def test_lattice_sums_equal_masked_window_sums(shape, rng):
    # one merged plane, the window sums over each CFA lattice's samples = box sums of q * M_c
    from srtorch.demosaic._residual import lattice_sums, phases_of
    from srtorch.demosaic.kiku2013 import _row_masks

    q = torch.rand(2, 1, *shape, generator=rng, dtype=torch.float64)
    mr, mgr, mb, mgb = _row_masks(masks_for(q, "GRBG"))
    M = torch.cat([mr, mgr, mb, mgb], 1)
    for rx, ry in [(3, 3), (5, 5), (5, 0), (2, 1), (0, 2)]:
        torch.testing.assert_close(
            lattice_sums(q, phases_of(M), rx, ry), box_sum(q * M, rx, ry), atol=1e-12, rtol=0
        )
    Mc = torch.cat([mr + mb, mgr + mgb], 1)  # one lattice per row: row-only windows
    torch.testing.assert_close(
        lattice_sums(q, phases_of(Mc), 5, 0), box_sum(q * Mc, 5, 0), atol=1e-12, rtol=0
    )


@pytest.mark.parametrize("kind", ["ri", "mlri"])
def test_strips_give_the_whole_image_result(kind, monkeypatch):
    # RI / MLRI run in strips of rows at one thread: with the halos of _HALO the result is exact
    import srtorch.demosaic.kiku2013 as k13

    z = torch.rand(1, 1, 150, 40, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    whole = k13.red_blue_residual(z, k13.green_residual(z, "GBRG", kind), "GBRG", kind)
    monkeypatch.setattr(k13, "STRIP", 16 * 40)
    monkeypatch.setattr(k13, "STRIPS_AT_ANY_THREADS", True)
    torch.testing.assert_close(k13.residual_demosaic(z, "GBRG", kind), whole, atol=1e-12, rtol=0)


@pytest.mark.parametrize("kind", ["ri", "mlri"])
def test_merged_statistics_equal_the_masked_guided_filter(kind, rng):
    # red / blue step: the lattice path (merged planes) equals the generic masked guided filter
    from srtorch.demosaic._residual import hfilter, lattice_guided_filter, vfilter
    from srtorch.demosaic.kiku2013 import _LAP2_HALF

    z = torch.rand(2, 1, 13, 16, generator=rng, dtype=torch.float64)
    g = torch.rand(2, 1, 13, 16, generator=rng, dtype=torch.float64)
    M = masks_for(z, "BGGR")[:, 0::2]
    I, p = g.expand(2, 2, 13, 16), z * M
    lap_of = lambda x: hfilter(x, _LAP2_HALF) + vfilter(x, _LAP2_HALF)  # noqa: E731
    lap = {"lap_I": lap_of(I * M), "lap_p": lap_of(p)} if kind == "mlri" else {}
    want = masked_guided_filter(I, p, M, 5, 5, kind=kind, **lap)
    lap_s = {"lap_i_s": lap_of(g), "lap_p_s": lap_of(z)} if kind == "mlri" else {}
    got = lattice_guided_filter(I, M, g, z, 5, 5, kind=kind, **lap_s)
    torch.testing.assert_close(got, want, atol=1e-10, rtol=0)
