"""``path="map_local"``: the default MAP solver through the local flow (:func:`solve_map_flow`), with the
robust re-weighting on the flow's residuals (issue 15)."""

from __future__ import annotations

import pytest
import torch

from srtorch.pipelines import enhance_burst
from srtorch.pipelines.choose import MAP_LOCAL_OPTIONS, solve_map_flow
from srtorch.pipelines.synthetic import textured_scene
from srtorch.registration import homography_flow
from srtorch.solvers import super_resolve
from srtorch.synth import synthesize_burst

OPTS = {"prior": "gmrf", "lam": 5e-4, "precondition": "fourier", "tau": 0.01, "max_iter": 8}


def _static(seed=0, size=64, n=5, psf=0.7, noise=0.003):
    g = torch.Generator().manual_seed(seed)
    sb = synthesize_burst(textured_scene(g, 3, size), n, 2, psf=psf, noise_sigma=noise, generator=g)
    return sb.frames[0], sb.H_ref_src[0], sb.hr[0]


def _psnr(a, b):
    return float(10 * torch.log10(1 / (a - b).square().mean()))


class TestSolveMapFlow:
    def test_homography_flow_is_the_homography_solve(self):
        # a flow that is exactly the homographies' motion: the same problem as the homography MAP solve
        y, H, _ = _static()
        y, H = y.double(), H.double()
        fl = homography_flow(H, y.shape[-2:])
        a = solve_map_flow(y[None], fl[None], None, 2, 0.7, 0, OPTS, H_ref_src=H[None]).x
        b = super_resolve(y[None], H, 2, psf=0.7, method="cg", tile=0, **OPTS).x
        torch.testing.assert_close(a, b, atol=1e-3, rtol=0)

    def test_robust_rounds_on_a_static_burst_change_little(self):
        y, H, hr = _static()
        fl = homography_flow(H, y.shape[-2:])
        a = solve_map_flow(y[None], fl[None], None, 2, 0.7, 0, OPTS, H_ref_src=H[None]).x
        b = solve_map_flow(y[None], fl[None], None, 2, 0.7, 0, OPTS, H_ref_src=H[None], robust_rounds=2).x
        assert b.shape == a.shape == (1, 3, 64, 64)
        s = (slice(None), slice(8, -8), slice(8, -8))  # the interior, where every frame sees the scene
        assert abs(_psnr(a[0][s], hr[s]) - _psnr(b[0][s], hr[s])) < 1.0

    def test_robust_rounds_reject_a_wrong_frame_region(self):
        # a frame whose patch disagrees with the others (an occlusion the flow does not explain): the
        # re-weighting drops it and the estimate there moves back to the other frames' evidence
        y, H, hr = _static(noise=0.002)
        bad = y.clone()
        bad[2, :, 10:26, 10:26] = 1 - bad[2, :, 10:26, 10:26]
        fl = homography_flow(H, y.shape[-2:])
        plain = solve_map_flow(bad[None], fl[None], None, 2, 0.7, 0, OPTS).x[0]
        rob = solve_map_flow(bad[None], fl[None], None, 2, 0.7, 0, OPTS, robust_rounds=2).x[0]
        sl = (slice(None), slice(24, 48), slice(24, 48))
        assert _psnr(rob[sl], hr[sl]) > _psnr(plain[sl], hr[sl]) + 3

    def test_dtype_and_device_follow_input(self):
        y, H, _ = _static(size=48, n=4)
        fl = homography_flow(H, y.shape[-2:])
        x = solve_map_flow(y[None].double(), fl[None].double(), None, 2, 0.7, 0, OPTS, robust_rounds=1).x
        assert x.dtype == torch.float64 and x.device == y.device

    @pytest.mark.cuda
    def test_cuda(self):
        if not torch.cuda.is_available():
            pytest.skip("no CUDA device")
        y, H, _ = _static(size=48, n=4)
        fl = homography_flow(H, y.shape[-2:])
        a = solve_map_flow(y[None], fl[None], None, 2, 0.7, 0, OPTS, robust_rounds=1).x
        b = solve_map_flow(y[None].cuda(), fl[None].cuda(), None, 2, 0.7, 0, OPTS, robust_rounds=1).x
        assert b.is_cuda
        torch.testing.assert_close(b.cpu(), a, atol=1e-3, rtol=0)

    def test_errors(self):
        y, H, _ = _static(size=32, n=3)
        fl = homography_flow(H, y.shape[-2:])
        with pytest.raises(ValueError, match="robust_rounds"):
            solve_map_flow(y[None], fl[None], None, 2, 0.7, 0, OPTS, robust_rounds=-1)
        with pytest.raises(TypeError, match="robust option"):
            solve_map_flow(y[None], fl[None], None, 2, 0.7, 0, OPTS, robust_rounds=1, robust_options={"k": 1})


def test_pipeline_map_local_on_a_static_burst_is_map(monkeypatch):
    # the local flow of a static burst is its homographies: map_local reconstructs what map does
    y, H, hr = _static(size=112, n=5)
    m = enhance_burst(y, 2, homographies=H, path="map")
    # by default every tile falls back to the homographies and the map path runs
    dflt = enhance_burst(y, 2, homographies=H, path="map_local")
    assert dflt.path_choice["path"] == "map" and "fell back" in dflt.path_choice["note"]
    assert torch.equal(dflt.image, m.image)
    monkeypatch.setitem(MAP_LOCAL_OPTIONS, "rigid_as_map", False)  # the flow solve itself
    loc = enhance_burst(y, 2, homographies=H, path="map_local")
    assert loc.path_choice["path"] == "map_local" and loc.image.shape == m.image.shape == hr.shape
    assert loc.image.dtype == y.dtype
    assert abs(_psnr(loc.image, hr) - _psnr(m.image, hr)) < 0.5
    assert _psnr(loc.image, m.image) > 35
    assert MAP_LOCAL_OPTIONS["robust_rounds"] >= 0


class TestFallback:
    """``MAP_LOCAL_OPTIONS["fallback"]``: map_local's flow is the homography where the tiles do not clearly
    predict better (:func:`srtorch.registration.align_local` ``fallback=``)."""

    def test_static_burst_flow_is_the_homography(self, monkeypatch):
        from srtorch.pipelines.choose import path_stage

        y, H, _ = _static(size=96, n=5)
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "fallback", 0.5)
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "rigid_as_map", False)
        st = path_stage(y, H, 2, 0, path="map_local", psf=0.7, weights=None, confidence=None, sr_options=OPTS,
                        robust=False, robust_options=None, options=None, timings={})  # fmt: skip
        al = st.alignment
        assert al.tile_local is not None and not bool(al.tile_local.any())
        true = homography_flow(torch.linalg.inv(H), y.shape[-2:])
        torch.testing.assert_close(al.flow_src_ref, true, atol=1e-4, rtol=0)
        assert st.path == "map_local"
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "rigid_as_map", True)  # no local motion left: the map path
        st = path_stage(y, H, 2, 0, path="map_local", psf=0.7, weights=None, confidence=None, sr_options=OPTS,
                        robust=False, robust_options=None, options=None, timings={})  # fmt: skip
        assert st.path == "map" and "fell back" in st.to_dict()["note"]
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "fallback", None)  # no fallback: the rule never applies
        st = path_stage(y, H, 2, 0, path="map_local", psf=0.7, weights=None, confidence=None, sr_options=OPTS,
                        robust=False, robust_options=None, options=None, timings={})  # fmt: skip
        assert st.alignment.tile_local is None and st.path == "map_local"

    def test_moving_object_keeps_the_flow_in_the_choice(self, monkeypatch):
        from srtorch.pipelines.choose import choose_path
        from tests.pipelines.test_choose import SMALL, _moving

        frames, H = _moving()
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "fallback", 0.5)
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "rigid_as_map", True)
        ch = choose_path(frames, H, 2, psf=0.0, sr_options=OPTS, candidates=("map", "map_local"), **SMALL)
        assert ch.motion == "flow" and ch.path == "map_local"
        assert ch.psnr["map_local"] > ch.psnr["map"] + 2.0

    def test_static_burst_choice_candidate_is_map(self, monkeypatch):
        from srtorch.pipelines.choose import choose_path

        y, H, _ = _static(size=96, n=5)
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "fallback", 0.5)
        monkeypatch.setitem(MAP_LOCAL_OPTIONS, "rigid_as_map", True)
        small = {"crop": 32, "n_crops": 2, "n_heldout": 2}
        ch = choose_path(y, H, 2, psf=0.7, sr_options=OPTS, candidates=("map", "map_local"), **small)
        assert ch.path == "map"
        if ch.motion == "flow":  # the flow candidate was kept: rigid crops make it the map estimate
            assert ch.errors["map_local"] == ch.errors["map"]
