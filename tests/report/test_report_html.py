"""HTML report: sections present for the data a result has, embedded PNGs, atomic write."""

from __future__ import annotations

import base64
import os
import re
from types import SimpleNamespace

import pytest
import torch

from srtorch.report import REPORT_SECTIONS, build_report_html, write_report


@pytest.fixture(scope="module")
def enhanced():
    """A real EnhanceResult on a tiny photometric burst (3 exposures, known homographies)."""
    from srtorch.pipelines.burst_sr import enhance_burst
    from srtorch.pipelines.synthetic import synthetic_photometric_burst

    g = torch.Generator().manual_seed(0)
    sb = synthetic_photometric_burst(torch.rand(3, 32, 32, generator=g), 2, [1.0, 0.5, 2.0], generator=g)
    return enhance_burst(sb.frames, 2, homographies=sb.H_ref_src, max_iter=3), sb.frames


def _sections(page: str) -> list[str]:
    return re.findall(r"<section id='([a-z]+)'>", page)


def _pngs(page: str) -> list[bytes]:
    return [base64.b64decode(b) for b in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


class TestWriteReport:
    def test_smoke_full_result(self, enhanced, tmp_path):
        result, frames = enhanced
        p = write_report(result, tmp_path / "rep", inputs=frames)
        assert p == tmp_path / "rep" / "report.html"
        page = p.read_text()
        assert _sections(page) == list(REPORT_SECTIONS)
        assert "could not be drawn" not in page
        pngs = _pngs(page)
        # 3 thumbnails + overlays + curves + certainty + cost + 2 x (before, after)
        assert len(pngs) == page.count("<img") == 11
        assert all(b.startswith(b"\x89PNG\r\n\x1a\n") for b in pngs)
        assert "http" not in page.replace("http-equiv", "")  # self-contained: nothing fetched
        assert os.listdir(tmp_path / "rep") == ["report.html"]  # no temp file left

    def test_only_sections_with_data(self, enhanced):
        result, _ = enhanced
        page, secs = build_report_html(result)  # no inputs: no thumbnails, no overlays
        assert secs == ["summary", "photometric", "certainty", "convergence", "result"]
        assert _sections(page) == secs

    def test_crf_curves_and_dropped_frames(self):
        from srtorch.photometric import CameraResponse

        r = SimpleNamespace(
            image=torch.rand(3, 20, 24),
            crf=CameraResponse.gamma(2.2),
            frames_dropped=[{"index": 2, "path": "c.png", "reason": "failed: too few inliers"}],
            method="sd",
        )
        page, secs = build_report_html(r)
        assert secs == ["summary", "photometric", "result"]
        assert "failed: too few inliers" in page and "c.png" in page
        assert page.count("<img") == 3  # curves, result (whole), result (crop)

    def test_failed_frame_in_overlays(self, enhanced):
        result, frames = enhanced
        H = result.H_ref_src.clone()
        H[1] = float("nan")
        r = SimpleNamespace(H_ref_src=H, reference=0, status=["reference", "failed: no matches", "ok"])
        page, secs = build_report_html(r, inputs=frames)
        assert secs == ["summary", "inputs", "registration"]
        assert "failed: no matches" in page and "could not be drawn" not in page

    def test_html_escaped(self, tmp_path):
        r = SimpleNamespace(method="<script>x</script>")
        page = write_report(r, tmp_path, title="a & b").read_text()
        assert "<script>" not in page and "&lt;script&gt;" in page and "a &amp; b" in page

    def test_exception(self, tmp_path):
        (tmp_path / "file").write_text("x")
        with pytest.raises(NotADirectoryError, match="not a folder"):
            write_report(SimpleNamespace(), tmp_path / "file")
        with pytest.raises(TypeError, match="inputs must be"):
            write_report(SimpleNamespace(), tmp_path, inputs=[1, 2])
        with pytest.raises(ValueError, match=r"\(N, C, h, w\)"):
            write_report(SimpleNamespace(), tmp_path, inputs=torch.rand(3, 8, 8))

    def test_atomic_never_partial(self, tmp_path, monkeypatch):
        r = SimpleNamespace(image=torch.rand(3, 16, 16))
        p = write_report(r, tmp_path)
        old = p.read_bytes()

        def boom(*a, **k):
            raise OSError("disk full")

        monkeypatch.setattr(os, "replace", boom)
        with pytest.raises(OSError, match="disk full"):
            write_report(SimpleNamespace(image=torch.rand(3, 8, 8)), tmp_path)
        assert p.read_bytes() == old  # the old page is intact
        assert sorted(os.listdir(tmp_path)) == ["report.html"]  # and no temp file remains

    def test_degenerate_data_does_not_raise(self):
        r = SimpleNamespace(
            image=torch.full((1, 4, 4), float("nan")),
            history={"cost": [float("nan"), 0.0, -1.0], "rel_change": [0.0, 0.0]},
            weights=torch.zeros(2, 1, 4, 4),
        )
        page, secs = build_report_html(r)
        assert secs == ["summary", "certainty", "convergence", "result"]
