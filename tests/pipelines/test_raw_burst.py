"""Raw bursts end to end: green registration, colour, DSR/OSR, real DNGs (cropped)."""

from __future__ import annotations

import json

import pytest
import torch

from srtorch.core.checks import BurstError
from srtorch.demosaic import mosaic
from srtorch.io import Burst, load_burst
from srtorch.pipelines.raw_burst import (
    apply_color_matrix,
    camera_to_srgb_matrix,
    dsr,
    green_image,
    green_to_mosaic_homography,
    mosaic_to_green_homography,
    osr,
    process_raw_burst,
    srgb_decode,
    srgb_encode,
    white_balance_mosaic,
    white_balance_multipliers,
)
from srtorch.synth import synthesize_burst

_XYZ_FROM_SRGB = torch.tensor(
    [[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750], [0.0193339, 0.1191920, 0.9503041]],
    dtype=torch.float64,
)


def _scene(g: torch.Generator, size: int, cells: int = 16) -> torch.Tensor:
    x = torch.rand(1, 3, cells, cells, generator=g)
    return torch.nn.functional.interpolate(x, size=(size, size), mode="bicubic", align_corners=True)[0].clamp(
        0, 1
    )


def _shifted_crops(big: torch.Tensor, offsets, size: int) -> torch.Tensor:
    """``(N, 1, size, size)`` crops of one mosaic at even (dx, dy): frame p = reference p + (dx, dy)."""
    return torch.stack([big[:, dy : dy + size, dx : dx + size] for dx, dy in offsets])


# ----------------------------------------------------------------------------- green <-> mosaic


def test_green_image_averages_the_two_greens():
    rgb = torch.zeros(1, 3, 4, 6)
    rgb[:, 1] = torch.arange(24.0).view(4, 6)
    for cfa in ("RGGB", "BGGR", "GRBG", "GBRG"):
        g = green_image(mosaic(rgb, cfa), cfa)
        assert g.shape == (1, 1, 2, 3)
        # the two greens of block (u, v) are at (2v, 2u + a) and (2v + 1, 2u + 1 - a): mean = block centre
        want = rgb[:, 1:2].unfold(2, 2, 2).unfold(3, 2, 2).mean((-1, -2))
        assert torch.allclose(g, want), cfa


def test_homography_conversion_exact_on_a_synthetic_shift():
    g = torch.Generator().manual_seed(0)
    big = mosaic(_scene(g, 80)[None], "RGGB")[0]  # (1, 80, 80)
    offsets = [(0, 0), (4, 2), (2, 6)]
    frames = _shifted_crops(big, offsets, 64)
    greens = green_image(frames, "RGGB")
    for k, (dx, dy) in enumerate(offsets):
        # on the green grid the shift is exactly (dx/2, dy/2) green pixels ...
        a, b = dx // 2, dy // 2
        assert torch.equal(greens[k, 0, : 32 - b - 3, : 32 - a - 3], greens[0, 0, b : 32 - 3, a : 32 - 3])
        Hg = torch.eye(3, dtype=torch.float64)
        Hg[0, 2], Hg[1, 2] = a, b
        Hm = green_to_mosaic_homography(Hg)
        # ... and the mosaic homography is exactly the (dx, dy) translation
        want = torch.eye(3, dtype=torch.float64)
        want[0, 2], want[1, 2] = dx, dy
        assert torch.equal(Hm, want)
    # a general homography: round trip, and points map consistently through T
    Hg = torch.tensor([[1.01, 0.02, 0.7], [-0.01, 0.99, -0.3], [1e-4, -2e-4, 1.0]], dtype=torch.float64)
    Hm = green_to_mosaic_homography(Hg)
    assert torch.allclose(mosaic_to_green_homography(Hm), Hg, atol=1e-12)
    T = torch.tensor([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]], dtype=torch.float64)
    u = torch.tensor([5.0, 7.0, 1.0], dtype=torch.float64)
    q_g = Hg @ u
    q_m = Hm @ (T @ u)
    assert torch.allclose((T @ q_g) / q_g[2], q_m / q_m[2], atol=1e-12)


@pytest.mark.parametrize("image", ["green", "green_half"])
def test_green_registration_recovers_even_shifts_in_mosaic_pixels(image):
    g = torch.Generator().manual_seed(1)
    big = mosaic(_scene(g, 140, cells=40)[None], "GRBG")[0] * 0.6 + 0.1
    offsets = [(0, 0), (2, 0), (0, 4), (6, 2)]
    frames = _shifted_crops(big, offsets, 128)
    res = process_raw_burst(frames, 1, cfa="GRBG", demosaic_options={"n_iter": 1}, registration_image=image,
                            generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert res.status[0] == "reference" and res.frames_used == [0, 1, 2, 3]
    assert res.registration_image == image
    got = res.H_ref_src[:, :2, 2]
    assert torch.allclose(got, torch.tensor(offsets, dtype=torch.float64), atol=0.05), got
    assert torch.allclose(res.H_ref_src, green_to_mosaic_homography(res.H_green))


def test_h_green_is_derived_from_h_ref_src():
    # H_green is a read-only view of H_ref_src on the green grid: translations halve, NaN stays NaN
    z = torch.full((3, 1, 16, 16), 0.4)
    H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
    H[1, 0, 2], H[2, 1, 2] = 2.0, -4.0
    none = {"white_balance": "none", "color_matrix": "none"}
    res = process_raw_burst(z, 1, cfa="RGGB", homographies=H, demosaic_options={"n_iter": 1}, **none)
    want = H.clone()
    want[1, 0, 2], want[2, 1, 2] = 1.0, -2.0
    assert torch.equal(res.H_green, want)
    assert res.to_dict()["H_green"] == want.tolist()
    with pytest.raises(AttributeError):
        res.H_green = want
    single = process_raw_burst(z, 1, cfa="RGGB", mode="single", **none)
    assert torch.equal(single.H_green[0], torch.eye(3, dtype=torch.float64))
    assert torch.isnan(single.H_green[1:]).all()


def test_frames_that_do_not_register_are_left_out():
    g = torch.Generator().manual_seed(2)
    big = mosaic(_scene(g, 140, cells=40)[None], "RGGB")[0] * 0.6 + 0.1
    frames = _shifted_crops(big, [(0, 0), (2, 2), (4, 0)], 128)
    frames[1] = 0.3  # a featureless frame: cannot register
    res = process_raw_burst(frames, 1, cfa="RGGB", demosaic_options={"n_iter": 1},
                            generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert res.frames_used == [0, 2]
    assert [d["index"] for d in res.frames_dropped] == [1]
    assert res.status[1].startswith("failed")
    assert not torch.isfinite(res.H_ref_src[1]).all()
    json.dumps(res.to_dict())  # NaN homographies become null


# ----------------------------------------------------------------------------- colour


def test_white_balance_and_colour_matrix_on_a_known_case():
    cam = torch.tensor([0.2, 0.4, 0.1])  # camera RGB of a grey patch under this illuminant
    wb = (2.0, 1.0, 4.0)  # -> (0.4, 0.4, 0.4) after white balance
    M = torch.tensor([[1.6, -0.4, -0.2], [-0.2, 1.5, -0.3], [0.0, -0.5, 1.5]], dtype=torch.float64)
    z = mosaic(cam.view(1, 3, 1, 1).expand(1, 3, 16, 16), "BGGR")
    meta = {
        "wb_multipliers": wb,
        "color_matrix": torch.cat([M, torch.zeros(3, 1, dtype=M.dtype)], 1).tolist(),
    }
    res = process_raw_burst(z, 1, cfa="BGGR", metadata=meta, mode="single", demosaic_method="bilinear")
    assert res.white_balance == [2.0, 1.0, 4.0] and res.white_balance_source == "camera"
    assert res.color_matrix_source == "color_matrix" and torch.allclose(res.color_matrix, M)
    assert torch.allclose(res.camera_rgb, torch.full_like(res.camera_rgb, 0.4), atol=1e-6)
    # rows of M sum to 1: white-balanced grey stays grey, and display = sRGB(0.4)
    assert torch.allclose(res.linear, torch.full_like(res.linear, 0.4), atol=1e-6)
    assert torch.allclose(res.image, srgb_encode(torch.tensor(0.4)).expand_as(res.image), atol=1e-6)
    # a coloured pixel: lin = M (wb * cam)
    c = torch.tensor([0.1, 0.3, 0.05], dtype=torch.float64)
    out = apply_color_matrix((torch.tensor(wb, dtype=torch.float64) * c).view(3, 1, 1), M).flatten()
    assert torch.allclose(out, M @ (torch.tensor(wb, dtype=torch.float64) * c))
    # white balance on the mosaic: each site by its colour's multiplier, clipped at 1
    zz = white_balance_mosaic(torch.full((1, 1, 2, 2), 0.3), "GRBG", (2.0, 1.0, 4.0))
    assert torch.allclose(zz[0, 0], torch.tensor([[0.3, 0.6], [1.0, 0.3]]))


def test_camera_matrix_from_rgb_xyz_matrix_and_fallbacks():
    # a camera whose RGB *is* linear sRGB: cam_xyz = inverse(xyz_from_srgb) -> rgb_cam = identity
    cam_xyz = torch.linalg.inv(_XYZ_FROM_SRGB)
    M, src = camera_to_srgb_matrix({"rgb_xyz_matrix": torch.cat([cam_xyz, torch.zeros(1, 3)], 0).tolist()})
    assert src == "rgb_xyz_matrix" and torch.allclose(M, torch.eye(3, dtype=torch.float64), atol=1e-6)
    # rows are normalised: a scaled camera still maps white to white
    M2, _ = camera_to_srgb_matrix({"rgb_xyz_matrix": (3.0 * cam_xyz).tolist()})
    assert torch.allclose(M2.sum(1), torch.ones(3, dtype=torch.float64), atol=1e-9)
    assert camera_to_srgb_matrix({"rgb_xyz_matrix": None, "color_matrix": None})[1] == "identity"
    # white balance: as shot, else daylight, multipliers scaled to min 1
    assert white_balance_multipliers({"daylight_wb": (2.0, 1.0, 1.5, 0.0)}) == ([2.0, 1.0, 1.5], "daylight")
    assert white_balance_multipliers({"wb_multipliers": (1.0, 0.5, 2.0)}) == ([2.0, 1.0, 4.0], "camera")
    assert white_balance_multipliers({"wb_multipliers": (2.0, 1.0, 1.5)}, "none") == ([1.0, 1.0, 1.0], "none")
    with pytest.raises(ValueError, match="white balance"):
        white_balance_multipliers({}, "tungsten")
    v = torch.linspace(0, 1, 11)
    assert torch.allclose(srgb_decode(srgb_encode(v)), v, atol=1e-6)


# ----------------------------------------------------------------------------- DSR / OSR / modes


def test_dsr_and_osr_improve_on_the_interpolated_reference():
    g = torch.Generator().manual_seed(4)
    sb = synthesize_burst(
        _scene(g, 72), 6, 2, psf=1.0, cfa="RGGB", noise_sigma=0.0, bits=None, max_shift=2.0,
        max_rotation_deg=0.5, max_scale=0.0, max_perspective=0.0, margin=4, generator=g,
    )  # fmt: skip
    from srtorch.demosaic import demosaic
    from srtorch.operators import upsample_to_hr

    gt = sb.hr

    def psnr(x):
        d = (x.clamp(0, 1) - gt)[..., 6:-6, 6:-6].double()
        return float(-10 * torch.log10((d**2).mean()))

    base = psnr(upsample_to_hr(demosaic(sb.frames[:, 0], "RGGB"), 2, "bicubic"))
    rd = dsr(sb.frames, sb.H_ref_src, 2, "RGGB", method="ibp", max_iter=15)
    ro = osr(sb.frames, sb.H_ref_src, 2, "RGGB", method="ibp", max_iter=15)
    assert rd.x.shape == ro.x.shape == gt.shape
    assert rd.info["pipeline"] == "dsr" and ro.info["pipeline"] == "osr"
    assert psnr(rd.x) > base + 1.0 and psnr(ro.x) > base + 1.0, (base, psnr(rd.x), psnr(ro.x))


def test_modes_and_multiframe_beats_single_frame():
    g = torch.Generator().manual_seed(5)
    sb = synthesize_burst(
        _scene(g, 64, cells=24), 4, 1, psf=None, cfa="RGGB", noise_sigma=0.01, max_shift=2.0,
        max_rotation_deg=0.5, max_scale=0.0, max_perspective=0.0, margin=4, generator=g,
    )  # fmt: skip
    z, H, gt = sb.frames[0], sb.H_ref_src[0], sb.hr[0]

    def psnr(x):
        return float(-10 * torch.log10(((x.clamp(0, 1) - gt)[:, 6:-6, 6:-6] ** 2).mean()))

    none = {"white_balance": "none", "color_matrix": "none"}
    single = process_raw_burst(z, 1, cfa="RGGB", homographies=H, mode="single", **none)
    multi = process_raw_burst(z, 1, cfa="RGGB", homographies=H, **none)
    assert multi.mode == "multiframe" and single.mode == "single"
    assert psnr(multi.camera_rgb) > psnr(single.camera_rgb) + 1.0
    up = process_raw_burst(z, 2, cfa="RGGB", homographies=H, mode="osr", method="ibp", max_iter=2, **none)
    assert up.image.shape == (3, 2 * gt.shape[1], 2 * gt.shape[2]) and up.sr_info["method"] == "ibp"
    with pytest.raises(ValueError, match="multiframe"):
        process_raw_burst(z, 2, cfa="RGGB", homographies=H, mode="multiframe")
    with pytest.raises(ValueError, match="even"):
        process_raw_burst(z, 1, cfa="RGGB", homographies=H, roi=(1, 0, 16, 16))
    with pytest.raises(BurstError, match="not a raw burst"):
        process_raw_burst(Burst(torch.rand(2, 3, 8, 8)))
    with pytest.raises(ValueError, match="cfa"):
        process_raw_burst(z)


# ----------------------------------------------------------------------------- real DNGs (cropped)


def test_dng_single_frame_matches_libraw_development(data_dir):
    rawpy = pytest.importorskip("rawpy")
    import numpy as np

    path = data_dir / "raw_dng" / "canon_eos_kiss_x4_colorchart.dng"
    if not path.exists():
        pytest.skip(f"{path} not found")
    roi = (600, 400, 256, 256)
    res = process_raw_burst([path], 1, mode="single", demosaic_method="bilinear", roi=roi)
    assert res.cfa == "RGGB" and res.white_balance_source == "camera"
    assert res.color_matrix_source == "color_matrix" and res.linear.shape == (3, 256, 256)
    with rawpy.imread(str(path)) as raw:
        lib = raw.postprocess(
            demosaic_algorithm=rawpy.DemosaicAlgorithm.LINEAR, use_camera_wb=True, no_auto_bright=True,
            output_bps=16, gamma=(1, 1), user_flip=0, output_color=rawpy.ColorSpace.sRGB,
        )  # fmt: skip
    x, y, w, h = roi
    ref = torch.from_numpy(lib[y : y + h, x : x + w].astype(np.float64) / 65535).permute(2, 0, 1)
    d = (res.linear.double().clamp(0, 1) - ref)[:, 4:-4, 4:-4]
    psnr = float(-10 * torch.log10((d**2).mean()))
    assert psnr > 60.0, psnr


def test_dng_burst_of_shifted_crops(data_dir):
    path = data_dir / "raw_dng" / "blackmagic_pocket4k_frame.dng"
    if not path.exists():
        pytest.skip(f"{path} not found")
    full = load_burst([path])
    offsets = [(0, 0), (2, 0), (0, 2)]
    x0, y0 = 2000, 1200
    frames = torch.stack(
        [full.frames[0, :, y0 + dy : y0 + dy + 192, x0 + dx : x0 + dx + 192] for dx, dy in offsets]
    )
    bb = Burst(frames, cfa=full.cfa, metadata=[full.metadata[0]] * 3, paths=[str(path)] * 3)
    res = process_raw_burst(bb, 1, demosaic_options={"n_iter": 1}, generator=torch.Generator().manual_seed(0))
    assert res.frames_used == [0, 1, 2] and res.mode == "multiframe"
    assert torch.allclose(res.H_ref_src[:, :2, 2], torch.tensor(offsets, dtype=torch.float64), atol=0.05)
    assert res.image.shape == (3, 192, 192) and bool(((res.image >= 0) & (res.image <= 1)).all())
    json.dumps(res.to_dict())


@pytest.mark.cuda
def test_raw_pipeline_cuda():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device; none is present")
    z = torch.full((3, 1, 32, 32), 0.25, device="cuda")
    H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
    H[1, 0, 2] = 0.5
    meta = {"wb_multipliers": (2.0, 1.0, 2.0)}
    for scale, mode in ((1, "multiframe"), (2, "dsr"), (2, "osr")):
        sr = {"method": "ibp", "max_iter": 2} if scale > 1 else {"demosaic_options": {"n_iter": 1}}
        res = process_raw_burst(z, scale, cfa="RGGB", metadata=meta, homographies=H, mode=mode, **sr)
        assert res.image.device.type == "cuda" and res.image.shape == (3, 32 * scale, 32 * scale)


def test_multiframe_takes_its_noise_sigma_from_the_noise_profile(monkeypatch):
    # with metadata["noise_profile"] the multi-frame path's noise-adapted default gets the profile's
    # sigma (white-balanced, RMS over the reference mosaic) instead of estimating it from the burst
    import srtorch.demosaic as dm
    from srtorch.pipelines.raw_burst import _profile_sigma

    seen = []
    real = dm.demosaic_multiframe

    def spy(*args, **kw):
        seen.append(kw)
        return real(*args, **kw)

    monkeypatch.setattr(dm, "demosaic_multiframe", spy)
    g = torch.Generator().manual_seed(0)
    z = 0.25 + 0.01 * torch.randn(3, 1, 32, 32, generator=g)
    H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
    H[1, 0, 2], H[2, 1, 2] = 0.5, -0.5
    meta = {"wb_multipliers": (2.0, 1.0, 2.0)}
    process_raw_burst(z, 1, cfa="RGGB", metadata=meta, homographies=H, mode="multiframe")
    assert "noise_sigma" not in seen[-1]  # estimated from the burst
    prof = (1e-4, 4e-6)
    noisy = {**meta, "noise_profile": prof}
    process_raw_burst(z, 1, cfa="RGGB", metadata=noisy, homographies=H, mode="multiframe")
    s = seen[-1]["noise_sigma"]
    assert 0 < s < 0.1
    # the formula: var = g alpha (g x) + g^2 beta per CFA channel, RMS over the mosaic
    flat = torch.full((4, 4), 0.5)
    want = ((2 * 1e-4 * 0.5 + 4 * 4e-6) * 0.5 + (1e-4 * 0.5 + 4e-6) * 0.5) ** 0.5
    assert _profile_sigma(flat, "RGGB", (2.0, 1.0, 2.0), prof) == pytest.approx(want)
    opts = {"noise_sigma": 0.02}
    process_raw_burst(z, 1, cfa="RGGB", metadata={**meta, "noise_profile": prof}, homographies=H,
                      mode="multiframe", demosaic_options=opts)  # fmt: skip
    assert seen[-1]["noise_sigma"] == 0.02  # a given sigma wins


def test_dsr_psf_auto_is_calibrated_on_the_burst_and_reported():
    g = torch.Generator().manual_seed(7)
    sb = synthesize_burst(
        _scene(g, 144, cells=36), 6, 2, psf=0.5, cfa="RGGB", noise_sigma=0.005, bits=None, max_shift=2.0,
        max_rotation_deg=0.5, max_scale=0.0, max_perspective=0.0, margin=4, generator=g,
    )  # fmt: skip
    z, H = sb.frames[0], sb.H_ref_src[0]
    none = {"white_balance": "none", "color_matrix": "none", "max_iter": 5}
    auto = process_raw_burst(z, 2, cfa="RGGB", homographies=H, mode="dsr", **none)
    cal = auto.sr_info["calibration"]
    assert set(cal) >= {"psf_sigma", "sigma_curve", "heldout"} and cal["seconds"] > 0
    # the report's σ is the one the solve used (demosaicking adds a little blur to the generator's 0.5)
    assert 0.3 <= cal["psf_sigma"] <= 1.0 and auto.sr_info["psf_sigma"] == pytest.approx(cal["psf_sigma"])
    fixed = process_raw_burst(z, 2, cfa="RGGB", homographies=H, mode="dsr", psf=1.0, **none)
    assert "calibration" not in fixed.sr_info and fixed.sr_info["psf_sigma"] == 1.0
    gt = sb.hr[0]

    def psnr(x):
        return float(-10 * torch.log10(((x.clamp(0, 1) - gt)[:, 8:-8, 8:-8] ** 2).mean()))

    assert psnr(auto.camera_rgb) > psnr(fixed.camera_rgb)
    # two frames: nothing left to hold out, the fallback σ with the reason
    two = process_raw_burst(z[:2], 2, cfa="RGGB", homographies=H[:2], mode="dsr", **none)
    assert two.sr_info["calibration"]["skipped"] and two.sr_info["calibration"]["psf"] == 1.0
    with pytest.raises(ValueError, match="psf"):
        process_raw_burst(z, 2, cfa="RGGB", homographies=H, mode="dsr", psf="wide", **none)
