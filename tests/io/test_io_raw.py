"""read_raw on the two real DNGs; CFA phase under crops; clear errors for bad raw files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from srtorch.io import ImageReadError, MissingFileError, RawFrame, read_raw, read_raw_info
from srtorch.io.raw import _cfa_name

BM = "blackmagic_pocket4k_frame.dng"
CANON = "canon_eos_kiss_x4_colorchart.dng"


@pytest.fixture(scope="module")
def canon(data_dir) -> RawFrame:
    return read_raw(data_dir / "raw_dng" / CANON)


@pytest.mark.data
class TestRealDNG:
    def test_canon_levels_and_cfa(self, canon):
        assert canon.cfa == "RGGB"
        assert canon.black_level == (2056.0,) * 4 and canon.white_level == 15000.0
        assert canon.mosaic.shape == (1, 1156, 1734) and canon.mosaic.dtype == torch.float32
        assert canon.size_hw == (1156, 1734) and canon.raw_size_hw == (1182, 1888)
        assert canon.crop_offset == (26, 152)
        assert 0.0 <= float(canon.mosaic.min()) and float(canon.mosaic.max()) <= 1.0
        assert canon.wb_multipliers is not None and canon.wb_multipliers[1] == 1.0
        assert canon.make == "Canon" and canon.bits == 14

    def test_canon_normalisation_exact(self, data_dir, canon):
        import rawpy

        with rawpy.imread(str(data_dir / "raw_dng" / CANON)) as r:
            vis = r.raw_image_visible.astype(np.float64)
        want = np.clip((vis - 2056) / (15000 - 2056), 0, 1)
        np.testing.assert_allclose(canon.mosaic[0].double().numpy(), want, rtol=0, atol=1e-6)

    def test_blackmagic(self, data_dir):
        f = read_raw(data_dir / "raw_dng" / BM)
        assert f.cfa == "RGGB" and f.black_level == (512.0,) * 4 and f.white_level == 65535.0
        assert f.mosaic.shape == (1, 2176, 4128)
        assert f.wb_multipliers == pytest.approx((2.206, 1.0, 1.887), abs=1e-3)
        assert f.exposure_s is None  # the file carries no exposure time

    def test_crops_keep_cfa_phase(self, data_dir, canon):
        p = data_dir / "raw_dng" / CANON
        full = read_raw(p, crop="none")
        assert full.mosaic.shape == (1, 1182, 1888) and full.cfa == "RGGB"  # margins 26/152 are even
        t, l = canon.crop_offset
        for dt, dl, want in [(0, 0, "RGGB"), (0, 1, "GRBG"), (1, 0, "GBRG"), (1, 1, "BGGR")]:
            f = read_raw(p, crop=(t + dt, l + dl, 40, 30))
            assert f.cfa == want and f.crop_offset == (t + dt, l + dl)
            assert torch.equal(f.mosaic[0], canon.mosaic[0, dt : dt + 40, dl : dl + 30])
        with pytest.raises(ImageReadError, match="outside"):
            read_raw(p, crop=(1180, 0, 10, 10))

    def test_info_without_pixels(self, data_dir):
        f = read_raw_info(data_dir / "raw_dng" / CANON)
        assert f.mosaic is None and f.cfa == "RGGB" and f.white_level == 15000.0

    def test_truncated_copy(self, data_dir, tmp_path, capfd):
        src = (data_dir / "raw_dng" / CANON).read_bytes()
        p = tmp_path / "cut.dng"
        p.write_bytes(src[: len(src) // 2])
        with pytest.raises(ImageReadError, match="truncated or corrupt raw data") as ei:
            read_raw(p)
        assert "\n" not in str(ei.value) and str(p) in str(ei.value)
        assert capfd.readouterr().err == ""  # LibRaw's own message goes into the error, not the terminal


class TestRawErrors:
    def test_missing(self, tmp_path):
        with pytest.raises(MissingFileError, match="no such file"):
            read_raw(tmp_path / "none.dng")

    def test_text_renamed_dng(self, tmp_path):
        p = tmp_path / "notes.dng"
        p.write_text("hello, not a raw file\n" * 10)
        with pytest.raises(ImageReadError) as ei:
            read_raw(p)
        assert "\n" not in str(ei.value) and str(p) in str(ei.value)

    def test_bad_crop(self, tmp_path):
        with pytest.raises(ValueError, match="unknown crop"):
            read_raw(tmp_path / "x.dng", crop="middle")

    def test_non_bayer_block(self):
        assert _cfa_name(np.array([[2, 1], [3, 0]]), "RGBG", "f.dng") == "BGGR"
        with pytest.raises(ImageReadError, match="not a Bayer pattern"):
            _cfa_name(np.array([[0, 0], [1, 2]]), "RGBG", "f.dng")
