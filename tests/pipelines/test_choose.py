"""The per-burst path choice (MAP / kernel-regression merge / MAP from the merge) by leave-one-frame-out."""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as tF

from srtorch.core.checks import BurstError, ShapeError
from srtorch.pipelines import enhance_burst
from srtorch.pipelines.choose import (
    DEFAULT_CANDIDATES,
    DEFAULT_CHOICE_OPTIONS,
    PATHS,
    PathChoice,
    choose_path,
    support_fraction,
)
from srtorch.pipelines.synthetic import textured_scene
from srtorch.synth import synthesize_burst

OPTS = {"prior": "gmrf", "lam": 5e-4, "precondition": "fourier", "tau": 0.01, "max_iter": 3}
SMALL = {"crop": 32, "n_crops": 2, "n_heldout": 2}


def _static(seed=0, size=96, n=6, psf=0.7, noise=0.003):
    g = torch.Generator().manual_seed(seed)
    sb = synthesize_burst(textured_scene(g, 3, size), n, 2, psf=psf, noise_sigma=noise, generator=g)
    return sb.frames[0], sb.H_ref_src[0]


def _moving(seed=0, S=128, n=7, noise=0.03):
    """x2 frames (S/2 px) of a static textured background seen at half-pixel steps and a square object
    (three quarters of the frame) of another texture moving by its own 1-1.5 LR px per frame; no blur."""
    g = torch.Generator().manual_seed(seed)
    m = 16
    bg = textured_scene(g, 3, S + 2 * m)
    ob = textured_scene(g, 3, S + 2 * m)
    bshift = [(0, 0), (1, 0), (0, 1), (1, 1), (1, 0), (0, 1), (1, 1)][:n]
    oshift = [(0, 0), (3, 2), (-2, 3), (3, -3), (-3, -2), (2, -3), (-3, 3)][:n]  # HR px
    a, b = S // 8, 7 * S // 8
    frames, Hs = [], []
    for (dx, dy), (ox, oy) in zip(bshift, oshift):
        hr = bg[:, m + dy : m + dy + S, m + dx : m + dx + S].clone()
        hr[:, a:b, a:b] = ob[:, m + a - oy : m + b - oy, m + a - ox : m + b - ox]  # object moved by (ox, oy)
        lr = tF.avg_pool2d(hr[None], 2)[0]
        frames.append((lr + noise * torch.randn(lr.shape, generator=g)).clamp(0, 1))
        H = torch.eye(3)
        H[0, 2], H[1, 2] = dx / 2, dy / 2
        Hs.append(H)
    return torch.stack(frames), torch.stack(Hs)


class TestChoosePath:
    def test_static_burst_keeps_map(self):
        frames, H = _static()
        ch = choose_path(frames, H, 2, psf=0.7, sr_options=OPTS, **SMALL)
        assert isinstance(ch, PathChoice) and set(ch.candidates) <= set(DEFAULT_CANDIDATES)
        assert ch.path in ("map", "map_blend", "map_blend_local", "map_edge")  # the deconvolving solver
        assert ch.psnr["map"] > ch.psnr["handheld"] + 1.0 and ch.predict_sigma["map"] > 0
        if ch.motion == "homography":  # the flow predicted no better than the true homographies
            assert ch.candidates == ["map", "handheld", "map_blend", "map_edge"]
        ch = choose_path(frames, H, 2, psf=0.7, sr_options=OPTS, candidates=("map", "handheld"), **SMALL)
        assert ch.path == "map" and ch.motion == "homography"

    def test_moving_object_picks_a_flow_aware_path(self):
        frames, H = _moving()
        ch = choose_path(frames, H, 2, psf=0.0, sr_options=OPTS, candidates=PATHS, **SMALL)
        assert ch.motion == "flow"
        assert ch.path in ("map_local", "handheld_local"), ch.psnr  # the paths that follow the motion
        assert ch.psnr[ch.path] > ch.psnr["map"] + 2.0

    def test_report_fields(self):
        frames, H = _static(n=5)
        ch = choose_path(frames, H, 2, psf=0.7, sr_options=OPTS, **SMALL)
        d = ch.to_dict()
        json.dumps(d)
        assert set(d["mse"]) == set(ch.candidates) and {"map", "handheld", "map_blend"} <= set(d["mse"])
        assert d["path"] == ch.path
        assert d["criterion"].startswith("leave-one-frame-out") and d["reason"]
        assert len(d["crops_yx"]) >= 1 and d["crop"] == 32 and d["heldout"] and 0 not in d["heldout"]

    def test_scores_agree_on_one_item(self):
        """One crop and one held-out frame: the items' mean PSNR at their best σ_p is the pooled MSE's."""
        frames, H = _static(n=5)
        kw = {"psf": 0.7, "sr_options": OPTS, "candidates": ("map", "handheld"), "crop": 32, "n_crops": 1,
              "n_heldout": 1}  # fmt: skip
        a = choose_path(frames, H, 2, score="frame_db", **kw)
        b = choose_path(frames, H, 2, score="pooled", **kw)
        assert DEFAULT_CHOICE_OPTIONS["score"] == "frame_db" and a.score == "frame_db" and b.score == "pooled"
        assert "frame_db" in a.to_dict()["criterion"]
        assert b.to_dict()["criterion"] == "leave-one-frame-out prediction MSE"
        for p in ("map", "handheld"):
            assert a.errors[p] == pytest.approx(b.errors[p], rel=1e-6)
            assert a.predict_sigma[p] == b.predict_sigma[p]

    def test_frame_db_is_the_mean_of_the_items_psnr(self):
        """Several items: ``frame_db``'s error, the geometric mean of the items' best MSE, is at most the
        pooled MSE at one σ_p where the items have the same pixel count (AM-GM, then each item's best σ_p)."""
        frames, H = _static(n=6)
        kw = {"psf": 0.7, "sr_options": OPTS, "candidates": ("map", "handheld"), **SMALL}
        a = choose_path(frames, H, 2, score="frame_db", **kw)
        b = choose_path(frames, H, 2, **kw)
        assert len(a.crops) * len(a.heldout) > 1
        for p in ("map", "handheld"):
            assert a.errors[p] <= b.errors[p] * (1 + 1e-6)
            assert a.psnr[p] >= b.psnr[p] - 1e-6
        with pytest.raises(ValueError, match="score"):
            choose_path(frames, H, 2, score="mean", **kw)

    def test_margin_keeps_the_default(self):
        frames, H = _moving()
        ch = choose_path(frames, H, 2, psf=0.0, sr_options=OPTS, candidates=PATHS, margin=0.99, **SMALL)
        assert ch.path == "map" and "margin" in ch.reason

    def test_errors(self):
        frames, H = _static(n=5)
        with pytest.raises(BurstError, match="at least 3 frames"):
            choose_path(frames[:2], H[:2], 2)
        with pytest.raises(ValueError, match="unknown path"):
            choose_path(frames, H, 2, candidates=("map", "magic"))
        with pytest.raises(ValueError, match="must include 'map'"):
            choose_path(frames, H, 2, candidates=("handheld",))
        with pytest.raises(ValueError, match="margin"):
            choose_path(frames, H, 2, margin=1.5)
        with pytest.raises(ShapeError):
            choose_path(frames, H[:3], 2)
        with pytest.raises(ValueError, match="needs a number"):
            choose_path(frames, H, 2, sr_options={"lam": "auto"})
        bad = frames.clone()
        bad[1, 0, 0, 0] = float("nan")
        with pytest.raises(ValueError, match="NaN|finite"):
            choose_path(bad, H, 2)

    def test_device_and_dtype_follow_input(self):
        frames, H = _static(n=4, size=64)
        ch = choose_path(frames.double(), H.double(), 2, psf=0.7, sr_options=OPTS, **SMALL)
        assert ch.path in DEFAULT_CANDIDATES

    @pytest.mark.cuda
    def test_cuda(self):
        if not torch.cuda.is_available():
            pytest.skip("no CUDA device")
        frames, H = _static(n=4, size=64)
        cpu = choose_path(frames, H, 2, psf=0.7, sr_options=OPTS, **SMALL)
        gpu = choose_path(frames.cuda(), H.cuda(), 2, psf=0.7, sr_options=OPTS, **SMALL)
        assert gpu.path == cpu.path
        for p in cpu.candidates:
            assert abs(gpu.psnr[p] - cpu.psnr[p]) < 0.05


class TestEnhanceBurstPath:
    def test_auto_is_the_default_and_reported(self):
        frames, H = _static(n=5, size=112)
        res = enhance_burst(frames, 2, homographies=H, path_options=SMALL)
        pc = res.path_choice
        assert pc["path"] in DEFAULT_CANDIDATES and set(pc["mse"]) == set(pc["candidates"])
        assert "path_choice" in res.timings
        rep = res.to_dict()
        json.dumps(rep)
        assert rep["path"]["path"] == pc["path"] and rep["path"]["reason"]
        assert "frame_db" in pc["criterion"]  # score="frame_db", the default
        po = enhance_burst(frames, 2, homographies=H, path_options={**SMALL, "score": "pooled"})
        assert po.path_choice["criterion"] == "leave-one-frame-out prediction MSE"

    def test_forced_paths(self):
        frames, H = _static(n=5, size=64)
        m = enhance_burst(frames, 2, homographies=H, path="map")
        assert m.method == "cg" and m.path_choice == {"path": "map"}
        hh = enhance_burst(frames, 2, homographies=H, path="handheld")
        assert hh.method == "handheld" and hh.path_choice["path"] == "handheld"
        assert hh.psf_sigma is not None and hh.calibration is not None
        mh = enhance_burst(frames, 2, homographies=H, path="map_from_handheld")
        assert mh.method == "cg" and mh.path_choice["path"] == "map_from_handheld"
        assert not torch.equal(mh.image, m.image)
        loc = enhance_burst(frames, 2, homographies=H, path="handheld_local")
        assert loc.method == "handheld" and loc.sr_info["motion"] == "flow"
        # an explicit solver is what the user asked for: no path stage
        assert enhance_burst(frames, 2, homographies=H, method="sd", max_iter=2).path_choice is None
        # method="handheld" still runs the merge alone
        alone = enhance_burst(frames, 2, homographies=H, method="handheld")
        assert alone.path_choice is None
        torch.testing.assert_close(alone.image, hh.image)

    def test_bad_path(self):
        frames, H = _static(n=4, size=48)
        with pytest.raises(ValueError, match="map_from_handheld"):
            enhance_burst(frames, 2, homographies=H, path="best")
        with pytest.raises(TypeError, match="unknown path option"):
            enhance_burst(frames, 2, homographies=H, path_options={"cropp": 3})

    def test_small_bursts_keep_map(self):
        frames, H = _static(n=2, size=112)
        res = enhance_burst(frames, 2, homographies=H)
        assert res.path_choice["path"] == "map" and "3" in res.path_choice["skipped"]
        frames, H = _static(n=5, size=64)  # frames smaller than the calibration crop: not calibrated
        res = enhance_burst(frames, 2, homographies=H)
        assert res.path_choice["path"] == "map" and "calibrat" in res.path_choice["skipped"]


def test_support_fraction():
    frames, H = _static(n=4, size=48)
    w = torch.ones(1, 4, 1, 24, 24)
    f = support_fraction(w, H, 2, 0.7, 0, (48, 48))
    assert f.shape == (1, 1, 48, 48) and float(f.min()) >= 0 and float(f.max()) <= 1
    assert float(f[..., 8:-8, 8:-8].min()) > 0.95  # every frame supports the interior
    w[:, 1:, :, 4:12, 4:12] = 0  # the robust weights left the reference alone there (HR 8..23)
    f = support_fraction(w, H, 2, 0.7, 0, (48, 48))
    assert float(f[..., 14:18, 14:18].max()) < 0.05 and float(f[..., 30:38, 30:38].min()) > 0.95


def test_blend_and_local_paths_run_in_the_pipeline():
    frames, H = _moving()
    m = enhance_burst(frames, 2, homographies=H, path="map")
    b = enhance_burst(frames, 2, homographies=H, path="map_blend_local")
    assert b.method == "cg" and b.path_choice["path"] == "map_blend_local"
    assert not torch.equal(b.image, m.image)
    loc = enhance_burst(frames, 2, homographies=H, path="map_local")
    assert loc.method == "cg" and loc.path_choice["path"] == "map_local" and loc.image.shape == m.image.shape
    assert loc.robust_weights is None


def test_map_from_x0_reaches_the_same_minimiser():
    """CG on the GMRF-regularised normal equations (convex): the start changes the iterates, not the limit."""
    from srtorch.solvers import super_resolve
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    frames, H = _static(n=5, size=48)
    frames, H = frames.double(), H.double()
    opts = {**OPTS, "lam": 0.05, "max_iter": 150, "tol": 0.0}
    a = super_resolve(frames[None], H, 2, psf=0.7, method="cg", tile=0, **opts).x
    x0 = merge_Wronski2019(frames, 2, H_ref_src=H).image[None]
    b = super_resolve(frames[None], H, 2, psf=0.7, method="cg", tile=0, x0=x0, **opts).x
    c = super_resolve(frames[None], H, 2, psf=0.7, method="cg", tile=0, x0=torch.zeros_like(x0), **opts).x
    torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    torch.testing.assert_close(a, c, atol=1e-5, rtol=0)
    # and few iterations from the two starts differ (the start matters only for early stopping)
    a3 = super_resolve(frames[None], H, 2, psf=0.7, method="cg", tile=0, **{**OPTS, "max_iter": 1}).x
    b3 = super_resolve(frames[None], H, 2, psf=0.7, method="cg", tile=0, x0=x0, **{**OPTS, "max_iter": 1}).x
    assert not torch.allclose(a3, b3, atol=1e-4)


def _blocks(seed=0, size=96, n=6, psf=0.5, noise=0.01):
    """Frames of a piecewise-constant scene (overlapping flat rectangles): edges the quadratic GMRF blurs
    at a strong weight and the edge-preserving prior keeps."""
    g = torch.Generator().manual_seed(seed)
    img = torch.rand(3, 1, 1, generator=g).expand(3, size, size).clone()
    for _ in range(24):
        y, x = torch.randint(0, size - 8, (2,), generator=g).tolist()
        hh, ww = torch.randint(6, size // 2, (2,), generator=g).tolist()
        img[:, y : y + hh, x : x + ww] = torch.rand(3, 1, 1, generator=g)
    sb = synthesize_burst(img[None], n, 2, psf=psf, noise_sigma=noise, generator=g)
    return sb.frames[0], sb.H_ref_src[0]


class TestMapEdge:
    """``"map_edge"``: the default solver with the edge-preserving prior (:data:`MAP_EDGE_OPTIONS`)."""

    STRONG = {**OPTS, "lam": 0.05}  # a weight at which the quadratic prior visibly blurs the edges

    def test_candidate_runs_and_wins_on_flat_regions(self):
        from srtorch.pipelines.choose import MAP_EDGE_OPTIONS

        assert "map_edge" in PATHS and MAP_EDGE_OPTIONS == {"edge": 2.0, "reweight": 1}
        frames, H = _blocks()
        ch = choose_path(
            frames, H, 2, psf=0.5, sr_options=self.STRONG, candidates=("map", "map_edge"), **SMALL
        )
        assert ch.candidates == ["map", "map_edge"] and set(ch.errors) == {"map", "map_edge"}
        assert ch.path == "map_edge" and ch.psnr["map_edge"] > ch.psnr["map"] + 0.5, ch.psnr
        d = ch.to_dict()
        json.dumps(d)
        assert "map_edge" in d["mse"] and "map_edge" in d["timings_s"]

    def test_same_as_map_without_the_options(self, monkeypatch):
        """On the crops it is exactly ``"map"``'s solve plus the edge options: with them emptied, equal."""
        from srtorch.pipelines import choose as choose_mod

        frames, H = _blocks(n=4, size=64)
        monkeypatch.setattr(choose_mod, "MAP_EDGE_OPTIONS", {})
        ch = choose_path(
            frames, H, 2, psf=0.5, sr_options=self.STRONG, candidates=("map", "map_edge"), **SMALL
        )
        assert ch.errors["map_edge"] == ch.errors["map"] and ch.path == "map"  # ties keep the default

    def test_dropped_without_a_difference_prior(self):
        frames, H = _blocks(n=4, size=64)
        ch = choose_path(frames, H, 2, psf=0.5, sr_options={**OPTS, "prior": "ridge"},
                         candidates=("map", "handheld", "map_edge"), **SMALL)  # fmt: skip
        assert ch.candidates == ["map", "handheld"] and "map_edge" not in ch.errors

    def test_device_and_dtype_follow_input(self):
        frames, H = _blocks(n=4, size=64)
        ch = choose_path(frames.double(), H.double(), 2, psf=0.5, sr_options=self.STRONG,
                         candidates=("map", "map_edge"), **SMALL)  # fmt: skip
        assert ch.path == "map_edge" and all(torch.isfinite(torch.tensor(v)) for v in ch.errors.values())
        res = enhance_burst(frames.double(), 2, homographies=H.double(), path="map_edge", lam=0.05)
        assert res.image.dtype == torch.float64

    @pytest.mark.cuda
    def test_cuda(self):
        if not torch.cuda.is_available():
            pytest.skip("no CUDA device")
        frames, H = _blocks(n=4, size=64)
        kw = dict(psf=0.5, sr_options=self.STRONG, candidates=("map", "map_edge"), **SMALL)
        cpu = choose_path(frames, H, 2, **kw)
        gpu = choose_path(frames.cuda(), H.cuda(), 2, **kw)
        assert gpu.path == cpu.path == "map_edge"
        for p in cpu.candidates:
            assert abs(gpu.psnr[p] - cpu.psnr[p]) < 0.05
        res = enhance_burst(frames.cuda(), 2, homographies=H.cuda(), path="map_edge", lam=0.05)
        assert res.image.device.type == "cuda" and res.sr_info["options"]["edge"] == 2.0

    def test_forced_path_solves_with_the_edge_prior(self):
        frames, H = _blocks(size=128)
        m = enhance_burst(frames, 2, homographies=H, path="map", lam=0.05)
        e = enhance_burst(frames, 2, homographies=H, path="map_edge", lam=0.05)
        assert e.method == "cg"
        assert e.path_choice == {"path": "map_edge", "solver_options": {"edge": 2.0, "reweight": 1}}
        assert e.sr_info["options"]["edge"] == 2.0 and e.sr_info["options"]["reweight"] == 1
        assert "edge" not in m.sr_info["options"] and "edge_eps" in e.sr_info["info"]
        assert e.psf_sigma == m.psf_sigma  # the PSF calibration stays quadratic
        assert not torch.equal(e.image, m.image)
        # and the same as the default solver given those options directly
        d = enhance_burst(frames, 2, homographies=H, path="map", lam=0.05, edge=2.0, reweight=1)
        torch.testing.assert_close(e.image, d.image)

    def test_chosen_by_auto_runs_the_final_solve_with_the_edge_prior(self):
        frames, H = _blocks(size=128)
        po = {**SMALL, "candidates": ("map", "map_blend", "map_edge")}
        res = enhance_burst(frames, 2, homographies=H, lam=0.05, path_options=po)
        pc = res.path_choice
        assert pc["path"] == "map_edge", pc["psnr_db"]
        assert pc["solver_options"] == {"edge": 2.0, "reweight": 1} and "map_edge" in pc["mse"]
        assert res.sr_info["options"]["edge"] == 2.0
        forced = enhance_burst(frames, 2, homographies=H, lam=0.05, path="map_edge")
        torch.testing.assert_close(res.image, forced.image)


def test_flow_solve_candidates_left_out_where_the_solve_tiles():
    from srtorch.pipelines.choose import FLOW_SOLVE_PATHS, _untiled_candidates_dropped

    opts: dict = {}
    assert _untiled_candidates_dropped(opts, (64, 64), 2, {}) is None and opts == {}  # not tiled
    note = _untiled_candidates_dropped(opts, (64, 64), 2, {"tile": 32})
    assert note is not None and "does not tile" in note
    assert "map" in opts["candidates"] and not set(opts["candidates"]) & set(FLOW_SOLVE_PATHS)
    # the pipeline: a tiled burst's choice never compares them, and the report says why
    frames, H = _moving()
    r = enhance_burst(frames, 2, homographies=H, tile=32)
    assert not set(r.path_choice["candidates"]) & set(FLOW_SOLVE_PATHS)
    assert "does not tile" in r.path_choice["note"]
