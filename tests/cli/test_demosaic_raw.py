"""``srtorch demosaic RAW``: one raw read (the ``srtorch.io`` loader of ``enhance``), same outputs."""

from __future__ import annotations

import pytest
import torch

import srtorch.io.raw
from srtorch.cli import main
from srtorch.io import read_image, read_raw

CANON, BLACKMAGIC = "canon_eos_kiss_x4_colorchart.dng", "blackmagic_pocket4k_frame.dng"


def _dng(data_dir, name):
    src = data_dir / "raw_dng" / name
    if not src.exists():
        pytest.skip(f"{src} not found")
    return src


@pytest.fixture
def dng(data_dir):
    return _dng(data_dir, CANON)


@pytest.fixture
def raw_reads(monkeypatch):
    """The frames decoded (every raw loader goes through ``srtorch.io.raw.read_raw``)."""
    frames = []
    real = srtorch.io.raw.read_raw

    def counted(*args, **kwargs):
        frames.append(real(*args, **kwargs))
        return frames[-1]

    monkeypatch.setattr(srtorch.io.raw, "read_raw", counted)
    return frames


# the 9-MP Blackmagic frame only in the path that changed most (it was read by read_raw)
@pytest.mark.parametrize(
    ("name", "develop"),
    [(CANON, False), (CANON, True), pytest.param(BLACKMAGIC, False, marks=pytest.mark.slow)],
    ids=["canon", "canon-develop", "bmpcc"],
)
def test_demosaic_raw_reads_once_and_matches_the_library(data_dir, name, develop, raw_reads, tmp_path):
    from srtorch.demosaic import demosaic
    from srtorch.pipelines.raw_burst import process_raw_burst

    src, out = _dng(data_dir, name), tmp_path / "out.tif"
    flags = ["--develop"] if develop else []
    assert main(["demosaic", str(src), "-o", str(out), "--method", "bilinear", "-q", *flags]) == 0
    assert len(raw_reads) == 1  # the file is decoded once
    raw = raw_reads[0]
    assert torch.equal(raw.mosaic, read_raw(src).mosaic)  # the same mosaic as read_raw's defaults
    if develop:
        want = process_raw_burst(src, 1, mode="single", demosaic_method="bilinear").image
    else:
        want = demosaic(raw.mosaic[None], raw.cfa, method="bilinear")[0]
    got = read_image(out)
    assert got.shape == want.shape
    # 16-bit output: within half a quantisation step (plus float rounding)
    assert float((got - want.clamp(0, 1)).abs().max()) <= 0.5001 / 65535


@pytest.mark.parametrize("develop", [False, True], ids=["camera_rgb", "develop"])
def test_demosaic_raw_pattern_contradiction_is_bad_input(dng, develop, tmp_path, capsys):
    cfa = read_raw(dng).cfa
    other = "BGGR" if cfa != "BGGR" else "RGGB"
    flags = ["--develop"] if develop else []
    rc = main(["demosaic", str(dng), "--pattern", other, "-o", str(tmp_path / "x.tif"), *flags])
    assert rc == 2
    assert f"contradicts the raw file's CFA {cfa}" in capsys.readouterr().err
    assert not (tmp_path / "x.tif").exists()


def test_develop_needs_a_raw_file(tmp_path, capsys):
    from srtorch.io import write_image

    png = tmp_path / "m.png"
    write_image(png, torch.full((1, 8, 8), 0.5))
    # refused before reading: the missing --pattern is not what is reported
    assert main(["demosaic", str(png), "-o", str(tmp_path / "x.tif"), "--develop"]) == 2
    assert "--develop needs a raw file" in capsys.readouterr().err
