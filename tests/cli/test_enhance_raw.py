"""``srtorch enhance RAW...``: raw bursts through the raw pipeline; batch ``enhance`` on raw."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from srtorch.cli import main
from srtorch.io import write_image

DNG = "canon_eos_kiss_x4_colorchart.dng"


@pytest.fixture
def dng(data_dir, tmp_path):
    src = data_dir / "raw_dng" / DNG
    if not src.exists():
        pytest.skip(f"{src} not found")
    return src


def _bits_of(path) -> str:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return str(inp.spec().format)
    finally:
        inp.close()


def test_enhance_raw_scale1_writes_16bit_tiff_and_report(dng, tmp_path):
    out, lin, rep = tmp_path / "out.tif", tmp_path / "lin.tif", tmp_path / "rep.json"
    rc = main(["enhance", str(dng), str(dng), "--scale", "1", "-o", str(out), "--linear", str(lin),
               "--roi", "600,400,96,96", "--json", str(rep), "-q"])  # fmt: skip
    assert rc == 0
    assert _bits_of(out) == "uint16" and _bits_of(lin) == "uint16"
    from srtorch.io import read_image

    img, lin_img = read_image(out), read_image(lin)
    assert img.shape == (3, 96, 96) and lin_img.shape == (3, 96, 96)
    # display = sRGB(linear): brighter than linear in the mid-tones
    assert float(img.mean()) > float(lin_img.mean())
    r = json.loads(rep.read_text())
    assert r["mode"] == "multiframe" and r["scale"] == 1 and r["cfa"] == "RGGB"
    assert r["registration_status"] == ["reference", "ok"]
    assert r["white_balance_source"] == "camera" and r["color_matrix_source"] == "color_matrix"
    assert abs(r["H_ref_src"][1][0][2]) < 0.05 and abs(r["H_ref_src"][1][1][2]) < 0.05  # same file twice
    assert r["roi"] == [600, 400, 96, 96]


def test_enhance_raw_scale2_dsr_exr(dng, tmp_path):
    out = tmp_path / "out.exr"
    hj = tmp_path / "H.json"
    hj.write_text(json.dumps(torch.eye(3).repeat(2, 1, 1).tolist()))
    rc = main(["enhance", str(dng), str(dng), "--scale", "2", "-o", str(out), "--homographies", str(hj),
               "--roi", "600,400,32,32", "--method", "ibp", "--iterations", "2", "-q"])  # fmt: skip
    assert rc == 0
    from srtorch.io import read_image

    assert read_image(out).shape == (3, 64, 64)


def test_enhance_refuses_mixed_raw_and_non_raw(tmp_path, capsys):
    png = tmp_path / "a.png"
    write_image(png, torch.full((3, 8, 8), 0.5))
    fake = tmp_path / "b.dng"
    fake.write_bytes(b"not really a dng")
    rc = main(["enhance", str(png), str(fake), "--scale", "2", "-o", str(tmp_path / "o.png")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "cannot mix raw and non-raw" in err and "b.dng" in err
    assert not (tmp_path / "o.png").exists()


def test_enhance_raw_refuses_hdr(dng, tmp_path, capsys):
    rc = main(["enhance", str(dng), "--scale", "1", "--hdr", "-o", str(tmp_path / "o.png")])
    assert rc == 2 and "--hdr is not supported for raw" in capsys.readouterr().err


def test_batch_enhance_task_runs_raw_bursts(dng, tmp_path):
    from srtorch.pipelines.batch import BurstJob
    from srtorch.pipelines.jobs import task_enhance

    d = tmp_path / "burst"
    d.mkdir()
    for i in range(2):
        shutil.copy(dng, d / f"f{i}.dng")
    settings = {"task": "enhance", "scale": 1, "roi": [600, 400, 64, 64], "raw_mode": "single"}
    job = BurstJob("raw", (str(d / "f0.dng"), str(d / "f1.dng")), settings)
    outdir = tmp_path / "out"
    outdir.mkdir()
    rep = task_enhance(job, outdir)
    assert rep["status"] == "ok" and rep["mode"] == "single" and rep["frames_used"] == 1
    assert rep["registration_status"] == ["reference", "unused: mode single"]
    assert (outdir / "result.png").exists() and (outdir / "linear.tif").exists()
    assert _bits_of(outdir / "linear.tif") == "uint16"
    bad = BurstJob("x", job.frames, {**job.settings, "raw_mode": "nope"})
    with pytest.raises(ValueError, match="raw mode"):
        task_enhance(bad, outdir)


def test_demosaic_cli_raw_16bit_and_develop(dng, tmp_path):
    from srtorch.io import read_image

    plain, dev = tmp_path / "plain.tif", tmp_path / "dev.tif"
    assert main(["demosaic", str(dng), "-o", str(plain), "--method", "bilinear", "-q"]) == 0
    assert main(["demosaic", str(dng), "-o", str(dev), "--method", "bilinear", "--develop", "-q"]) == 0
    assert _bits_of(plain) == "uint16" and _bits_of(dev) == "uint16"
    a, b = read_image(plain), read_image(dev)
    assert a.shape == b.shape == (3, 1156, 1734)
    # developed: white balance lifts red/blue over green, sRGB encoding brightens
    assert float(b.mean()) > 2 * float(a.mean())
    png = tmp_path / "m.png"
    write_image(png, torch.full((1, 8, 8), 0.5))
    assert main(["demosaic", str(png), "--pattern", "RGGB", "-o", str(tmp_path / "x.tif"), "--develop"]) == 2
