"""Crops that see (or avoid) an independently moving object (issue 15, session 9): the PSF calibration's
crops placed where the homographies explain the burst (``calibration_options`` ``motion_crops``), the
path choice's extra crop where they explain it worst (``path_options`` ``motion_crop``), and the
``map_edge_local`` path (the edge-preserving prior through the local flow); all three in the defaults."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as tF

from srtorch.pipelines import enhance_burst
from srtorch.pipelines.burst_sr import calibrate_psf, explained_map, motion_explained_map
from srtorch.pipelines.calibrate import choose_crops, choose_motion_crop
from srtorch.pipelines.choose import DEFAULT_CANDIDATES, choose_path, path_stage
from srtorch.pipelines.synthetic import textured_scene
from srtorch.synth import synthesize_burst

OPTS = {"prior": "gmrf", "lam": 5e-4, "precondition": "fourier", "tau": 0.01, "max_iter": 3}


def _object_burst(seed=0, S=128, n=7, noise=0.005, obj=(8, 56, 8, 56)):
    """x2 frames (S/2 LR px) of a smooth background seen at half-pixel steps and a strongly textured
    square (HR rows/cols ``obj``) moving by its own 2-3 HR px per frame; no optical blur. The texture is
    on the object, so texture-placed crops land on it."""
    g = torch.Generator().manual_seed(seed)
    m = 16
    bg = tF.interpolate(torch.rand(1, 3, 12, 12, generator=g), size=(S + 2 * m,) * 2, mode="bicubic",
                        align_corners=False)[0].clamp(0, 1)  # fmt: skip
    bg = bg + 0.5 * (textured_scene(g, 3, S + 2 * m) - 0.5) * 0.3  # a little texture everywhere
    ob = textured_scene(g, 3, S + 2 * m)
    bshift = [(0, 0), (1, 0), (0, 1), (1, 1), (1, 0), (0, 1), (1, 1)][:n]
    oshift = [(0, 0), (3, 2), (-2, 3), (3, -3), (-3, -2), (2, -3), (-3, 3)][:n]
    y0, y1, x0, x1 = obj
    frames, Hs = [], []
    for (dx, dy), (ox, oy) in zip(bshift, oshift):
        hr = bg[:, m + dy : m + dy + S, m + dx : m + dx + S].clone()
        hr[:, y0:y1, x0:x1] = ob[:, m + y0 - oy : m + y1 - oy, m + x0 - ox : m + x1 - ox]
        lr = tF.avg_pool2d(hr[None], 2)[0]
        frames.append((lr + noise * torch.randn(lr.shape, generator=g)).clamp(0, 1))
        H = torch.eye(3)
        H[0, 2], H[1, 2] = dx / 2, dy / 2
        Hs.append(H)
    return torch.stack(frames), torch.stack(Hs)


def _static(seed=0, size=96, n=6, psf=0.5, noise=0.005):
    g = torch.Generator().manual_seed(seed)
    sb = synthesize_burst(textured_scene(g, 3, size), n, 2, psf=psf, noise_sigma=noise, generator=g)
    return sb.frames[0], sb.H_ref_src[0]


def _overlap(corner, crop, box):
    """Share of the crop inside the LR box ``(y0, y1, x0, x1)``."""
    (y, x), (y0, y1, x0, x1) = corner, box
    dy = max(0, min(y + crop, y1) - max(y, y0))
    dx = max(0, min(x + crop, x1) - max(x, x0))
    return dy * dx / crop**2


class TestExplainedMap:
    def test_follows_the_homography(self):
        # frame 1 disagrees on a square of its own grid; shifted by 3 px, the reference sees it 3 px further
        w = torch.ones(2, 1, 20, 20)
        w[1, :, 5:9, 5:9] = 0
        H = torch.eye(3).repeat(2, 1, 1)
        H[1, 0, 2] = 3.0  # frame pixel x -> reference x + 3
        m = explained_map(w, H, 0)
        assert m.shape == (20, 20)
        assert float(m[6, 9]) == 0.0 and float(m[6, 5]) == 1.0  # ref (6, 8..11) <- frame (6, 5..8)

    def test_min_and_mean(self):
        w = torch.ones(3, 1, 8, 8)
        w[1, :, 2:4, 2:4] = 0
        H = torch.eye(3).repeat(3, 1, 1)
        assert float(explained_map(w, H, 0)[3, 3]) == 0.0
        assert float(explained_map(w, H, 0, reduce="mean")[3, 3]) == pytest.approx(0.5)
        with pytest.raises(ValueError, match="reduce"):
            explained_map(w, H, 0, reduce="max")

    def test_static_burst_is_explained(self):
        frames, H = _static()
        m = motion_explained_map(frames, H, 0)
        assert float(m[4:-4, 4:-4].mean()) > 0.99  # (the frame border: partly seen, the 5x5 blur's padding)

    def test_moving_object_is_not(self):
        frames, H = _object_burst()
        m = motion_explained_map(frames, H, 0)
        assert float(m[8:24, 8:24].mean()) < 0.5 and float(m[36:, 36:].mean()) > 0.95


class TestCalibrationCrops:
    def test_weight_moves_the_crops(self):
        frames, H = _object_burst()
        plain = choose_crops(frames[0], 24, 2)
        assert max(_overlap(c, 24, (4, 28, 4, 28)) for c in plain) > 0.5  # the texture is on the object
        m = motion_explained_map(frames, H, 0)
        moved = choose_crops(frames[0], 24, 2, weight=m)
        assert all(_overlap(c, 24, (4, 28, 4, 28)) < 0.2 for c in moved)

    def test_motion_crops_calibrate_on_the_background(self):
        frames, H = _object_burst()
        kw = {"crop": 24, "n_crops": 2, "sigmas": (0.0, 0.3, 0.6, 0.9)}
        a, _ = calibrate_psf(frames, H, 2, motion_crops=False, **kw)
        b, _ = calibrate_psf(frames, H, 2, **kw)  # the default
        assert b.crops != a.crops
        assert all(_overlap(c, 24, (4, 28, 4, 28)) < 0.2 for c in b.crops)
        # no optical blur in this burst: the object's motion pulls the plain calibration wide
        assert b.psf_sigma < a.psf_sigma

    def test_static_burst_unchanged(self):
        frames, H = _static()
        a, _ = calibrate_psf(frames, H, 2, crop=32, n_crops=2, sigmas=(0.2, 0.5, 0.8), motion_crops=False)
        b, _ = calibrate_psf(frames, H, 2, crop=32, n_crops=2, sigmas=(0.2, 0.5, 0.8), motion_crops=True)
        assert a.crops == b.crops and a.psf_sigma == b.psf_sigma and a.sigma_errors == b.sigma_errors

    def test_unknown_option(self):
        frames, H = _static(size=48, n=3)
        with pytest.raises(TypeError, match="calibration option"):
            calibrate_psf(frames, H, 2, crop=16, motion_crop=True)


class TestChoiceMotionCrop:
    def test_motion_crop(self):
        frames, H = _object_burst()
        m = motion_explained_map(frames, H, 0)
        c = choose_motion_crop(frames[0], 24, m)
        assert c is not None and _overlap(c, 24, (4, 28, 4, 28)) > 0.5
        assert choose_motion_crop(frames[0], 24, torch.ones_like(m)) is None
        assert choose_motion_crop(frames[0], 64, m) is None  # no window fits

    def test_choice_adds_the_crop(self):
        frames, H = _object_burst()
        kw = {"psf": 0.0, "sr_options": OPTS, "crop": 24, "n_crops": 2, "n_heldout": 2,
              "candidates": ("map", "map_edge")}  # fmt: skip
        a = choose_path(frames, H, 2, **kw)  # on the object (the texture)
        m = torch.ones(64, 64)
        m[36:60, 36:60] = 0  # say the homographies do not explain the lower right
        b = choose_path(frames, H, 2, explained=m, **kw)  # motion_crop: the default
        c = choose_path(frames, H, 2, explained=m, motion_crop=False, **kw)  # the map is not used
        assert len(b.crops) == len(a.crops) + 1 and b.crops[:-1] == a.crops and c.crops == a.crops
        assert _overlap(b.crops[-1], 24, (36, 60, 36, 60)) > 0.5 and c.errors == a.errors
        m2 = motion_explained_map(frames, H, 0)  # the object's window is one of the texture crops already
        d = choose_path(frames, H, 2, explained=m2, motion_crop=True, **kw)
        assert d.crops == a.crops

    def test_pipeline_option(self):
        frames, H = _object_burst()
        m = motion_explained_map(frames, H, 0)
        r = enhance_burst(frames, 2, homographies=H, psf=None,
                          path_options={"motion_crop": True, "crop": 24, "n_crops": 2, "n_heldout": 2,
                                        "candidates": ["map", "map_edge"]})  # fmt: skip
        # the object's window is one of the texture crops already
        assert r.path_choice["crops_yx"] == [list(c) for c in choose_crops(frames[0], 24, 2)]
        assert choose_motion_crop(frames[0], 24, m) in [tuple(c) for c in r.path_choice["crops_yx"]]


class TestMapEdgeLocal:
    def test_forced_path_runs_through_the_flow(self):
        frames, H = _object_burst()
        e = enhance_burst(frames, 2, homographies=H, path="map_edge", psf=None)
        el = enhance_burst(frames, 2, homographies=H, path="map_edge_local", psf=None)
        assert el.path_choice["path"] == "map_edge_local" and el.path_choice["solver_options"]["edge"] == 2.0
        assert el.robust_weights is None and not torch.equal(el.image, e.image)

    def test_rigid_burst_runs_as_map_edge(self):
        frames, H = _static()
        e = enhance_burst(frames, 2, homographies=H, path="map_edge", psf=0.5)
        el = enhance_burst(frames, 2, homographies=H, path="map_edge_local", psf=0.5)
        assert el.path_choice["path"] == "map_edge" and "map_edge_local" in el.path_choice["note"]
        torch.testing.assert_close(el.image, e.image)

    def test_in_the_defaults(self):
        from srtorch.pipelines.choose import DEFAULT_CHOICE_OPTIONS
        from srtorch.pipelines.stages import DEFAULT_CALIBRATION_OPTIONS

        assert "map_edge_local" in DEFAULT_CANDIDATES and DEFAULT_CHOICE_OPTIONS["motion_crop"] is True
        assert DEFAULT_CALIBRATION_OPTIONS["motion_crops"] is True

    def test_candidate(self):
        frames, H = _object_burst()
        ch = choose_path(frames, H, 2, psf=0.0, sr_options=OPTS, crop=24, n_crops=2, n_heldout=2,
                         candidates=(*DEFAULT_CANDIDATES, "map_edge_local"))  # fmt: skip
        assert "map_edge_local" in ch.errors or ch.motion == "homography"
        ridge = choose_path(frames, H, 2, psf=0.0, sr_options={**OPTS, "prior": "ridge"}, crop=24, n_crops=2,
                            n_heldout=2, candidates=("map", "map_edge", "map_edge_local"))  # fmt: skip
        assert ridge.candidates == ["map"]

    def test_path_stage_rigid_fallback(self):
        frames, H = _static()
        st = path_stage(frames, H, 2, 0, path="map_edge_local", psf=0.5, weights=None, confidence=None,
                        sr_options=OPTS, robust=True, robust_options=None, options=None,
                        timings={})  # fmt: skip
        assert st.path == "map_edge" and st.sr_options == {"edge": 2.0, "reweight": 1}
