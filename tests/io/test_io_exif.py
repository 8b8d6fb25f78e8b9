"""The bounded TIFF/EXIF tag reader used for raw files OpenImageIO cannot open."""

from __future__ import annotations

import numpy as np
import pytest

from srtorch.io.exif import read_tiff_exif


def test_reads_exif_of_a_tiff(tmp_path):
    import OpenImageIO as oiio

    p = str(tmp_path / "e.tif")
    spec = oiio.ImageSpec(4, 3, 1, "uint16")
    spec.attribute("Make", "Acme")
    spec.attribute("Model", "Acme X1")
    spec.attribute("ExposureTime", 0.004)
    spec.attribute("FNumber", 5.6)
    spec.attribute("Exif:PhotographicSensitivity", 800)
    out = oiio.ImageOutput.create(p)
    assert out.open(p, spec)
    out.write_image(np.zeros((3, 4, 1), np.uint16))
    out.close()
    got = read_tiff_exif(p)
    assert got["make"] == "Acme" and got["model"] == "Acme X1"
    assert got["exposure_s"] == pytest.approx(0.004) and got["f_number"] == pytest.approx(5.6)
    assert got["iso"] == 800.0


@pytest.mark.parametrize("seed", range(20))
def test_garbage_never_raises(tmp_path, seed):
    rng = np.random.default_rng(seed)
    head = [b"II*\x00", b"MM\x00*"][seed % 2]
    body = rng.integers(0, 256, size=int(rng.integers(0, 600)), dtype=np.uint8).tobytes()
    p = tmp_path / "g.dng"
    p.write_bytes(head + body)
    assert isinstance(read_tiff_exif(p), dict)
    assert read_tiff_exif(tmp_path / "missing.dng") == {}


@pytest.mark.data
def test_dng_models(data_dir):
    d = data_dir / "raw_dng"
    assert read_tiff_exif(d / "blackmagic_pocket4k_frame.dng")["unique_camera_model"].startswith("Blackmagic")
    assert read_tiff_exif(d / "canon_eos_kiss_x4_colorchart.dng")["model"] == "Canon EOS Kiss X4"
