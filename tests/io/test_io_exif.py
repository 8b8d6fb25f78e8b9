"""The bounded TIFF/EXIF tag reader used for raw files OpenImageIO cannot open."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from srtorch.io.exif import read_tiff_exif


def _tiff(en: str) -> bytes:
    """A hand-made TIFF header: IFD0 (Make, Model, ExifIFD pointer) + EXIF IFD (t, N, ISO)."""
    magic = b"II*\x00" if en == "<" else b"MM\x00*"
    make, model = b"Acme\x00", b"Acme X1 Pro\x00"  # 5 bytes (offset), 12 bytes (offset)
    ifd0_off = 8
    ifd0_len = 2 + 3 * 12 + 4
    exif_off = ifd0_off + ifd0_len
    exif_len = 2 + 3 * 12 + 4
    data_off = exif_off + exif_len
    make_off, model_off = data_off, data_off + len(make)
    rat_off = model_off + len(model)
    ifd0 = struct.pack(en + "H", 3)
    ifd0 += struct.pack(en + "HHII", 0x010F, 2, len(make), make_off)
    ifd0 += struct.pack(en + "HHII", 0x0110, 2, len(model), model_off)
    ifd0 += struct.pack(en + "HHII", 0x8769, 4, 1, exif_off) + struct.pack(en + "I", 0)
    exif = struct.pack(en + "H", 3)
    exif += struct.pack(en + "HHII", 0x829A, 5, 1, rat_off)
    exif += struct.pack(en + "HHII", 0x829D, 5, 1, rat_off + 8)
    exif += struct.pack(en + "HHI", 0x8827, 3, 1) + struct.pack(en + "HH", 800, 0) + struct.pack(en + "I", 0)
    rats = struct.pack(en + "IIII", 1, 250, 56, 10)
    return magic + struct.pack(en + "I", ifd0_off) + ifd0 + exif + make + model + rats


@pytest.mark.parametrize("en", ["<", ">"])
def test_reads_exif_tags(tmp_path, en):
    p = tmp_path / "e.dng"
    p.write_bytes(_tiff(en))
    got = read_tiff_exif(p)
    assert got == {"make": "Acme", "model": "Acme X1 Pro", "exposure_s": 0.004, "f_number": 5.6, "iso": 800.0}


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
