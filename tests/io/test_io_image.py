"""read_image / write_image: round trips, atomic writes, protected inputs, clear errors."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from srtorch.core.checks import ShapeError, SrtorchError
from srtorch.io import (
    ImageReadError,
    ImageWriteError,
    MissingFileError,
    read_image,
    read_image_info,
    read_image_with_info,
    write_image,
)


def _levels(rng: torch.Generator, shape, maxv: int) -> torch.Tensor:
    return torch.randint(0, maxv + 1, shape, generator=rng).double() / maxv


class TestRoundTrip:
    @pytest.mark.parametrize(
        ("ext", "bits", "maxv"),
        [(".png", 8, 255), (".png", 16, 65535), (".tif", 16, 65535), (".tif", 8, 255), (".tiff", 16, 65535)],
    )
    @pytest.mark.parametrize("channels", [1, 3, 4])
    def test_integer_exact(self, tmp_path, rng, ext, bits, maxv, channels):
        x = _levels(rng, (channels, 5, 7), maxv)  # non-square, odd sizes
        p = write_image(tmp_path / f"x{ext}", x, bits=bits)
        y, info = read_image_with_info(p, dtype=torch.float64)
        assert y.shape == (channels, 5, 7) and y.dtype == torch.float64
        assert torch.equal(y, x)
        assert info.bit_depth == bits and info.channels == channels and info.size_hw == (5, 7)
        assert torch.equal(read_image(p), x.float())  # float32 default

    def test_exr_float_exact(self, tmp_path, rng):
        x = torch.randn(3, 6, 4, generator=rng) * 10  # radiance: beyond [0, 1], negative kept
        write_image(tmp_path / "x.exr", x, float_type="float")
        y, info = read_image_with_info(tmp_path / "x.exr")
        assert torch.equal(y, x) and info.is_float and info.format == "float"

    def test_exr_half(self, tmp_path, rng):
        x = torch.rand(3, 6, 4, generator=rng) * 100
        write_image(tmp_path / "h.exr", x)  # half by default
        y, info = read_image_with_info(tmp_path / "h.exr")
        assert info.format == "half"
        assert torch.equal(y, x.half().float())

    def test_clip_and_round(self, tmp_path):
        x = torch.tensor([[[-0.5, 0.0, 0.4 / 255, 0.6 / 255, 1.0, 1.5]]])
        write_image(tmp_path / "c.png", x, bits=8)
        y = read_image(tmp_path / "c.png", dtype=torch.float64) * 255
        assert y.flatten().tolist() == [0, 0, 0, 1, 255, 255]

    def test_hw_tensor_and_jpeg(self, tmp_path, rng):
        x = torch.rand(16, 16, generator=rng)
        write_image(tmp_path / "g.jpg", x)
        y = read_image(tmp_path / "g.jpg")
        assert y.shape == (1, 16, 16)
        assert (y - x).abs().mean() < 0.05  # lossy but close


class TestAtomicWrite:
    def test_no_temp_left_and_replaces(self, tmp_path, rng):
        p = tmp_path / "out.png"
        write_image(p, torch.zeros(3, 4, 4))
        write_image(p, torch.ones(3, 4, 4))
        assert sorted(os.listdir(tmp_path)) == ["out.png"]
        assert torch.equal(read_image(p), torch.ones(3, 4, 4))

    def test_failed_write_leaves_nothing(self, tmp_path, monkeypatch):
        import srtorch.io.image as image_mod

        p = tmp_path / "keep.png"
        write_image(p, torch.zeros(3, 4, 4))
        before = p.read_bytes()
        real = image_mod._oiio()

        class FailingOutput:
            def __init__(self, path):
                self.path = path

            def open(self, path, spec):
                with open(path, "wb") as f:
                    f.write(b"\x89PNG partial")  # a partial file in the temp path
                return True

            def write_image(self, arr):
                raise OSError("disk full (simulated)")

            def close(self):
                return True

            def geterror(self):
                return ""

        class FakeOIIO:
            ImageSpec = real.ImageSpec

            class ImageOutput:
                @staticmethod
                def create(path):
                    return FailingOutput(path)

            @staticmethod
            def geterror():
                return ""

        monkeypatch.setattr(image_mod, "_oiio", lambda: FakeOIIO)
        with pytest.raises(OSError, match="disk full"):
            write_image(p, torch.ones(3, 4, 4))
        with pytest.raises(OSError, match="disk full"):
            write_image(tmp_path / "new.png", torch.ones(3, 4, 4))
        assert sorted(os.listdir(tmp_path)) == ["keep.png"]  # no temp, no partial new file
        assert p.read_bytes() == before

    def test_protect_inputs(self, tmp_path):
        src = tmp_path / "in.png"
        write_image(src, torch.zeros(3, 4, 4))
        before = src.read_bytes()
        other_spelling = tmp_path / "." / "in.png"
        with pytest.raises(ImageWriteError, match=r"in\.png: is an input of this call"):
            write_image(other_spelling, torch.ones(3, 4, 4), protect=[src])
        link = tmp_path / "link.png"
        link.symlink_to(src)
        with pytest.raises(ImageWriteError, match="is an input"):
            write_image(link, torch.ones(3, 4, 4), protect=[str(src)])
        assert src.read_bytes() == before
        write_image(tmp_path / "out.png", torch.ones(3, 4, 4), protect=[src])  # other paths fine

    def test_overwrite_false(self, tmp_path):
        p = write_image(tmp_path / "a.png", torch.zeros(1, 2, 2))
        with pytest.raises(ImageWriteError, match="exists"):
            write_image(p, torch.zeros(1, 2, 2), overwrite=False)


class TestWriteErrors:
    def test_exception(self, tmp_path):
        with pytest.raises(ImageWriteError, match="unsupported output extension"):
            write_image(tmp_path / "a.gif", torch.zeros(3, 2, 2))
        with pytest.raises(ImageWriteError, match="cannot store 16-bit"):
            write_image(tmp_path / "a.jpg", torch.zeros(3, 2, 2), bits=16)
        with pytest.raises(ImageWriteError, match="NaN"):
            write_image(tmp_path / "a.png", torch.full((3, 2, 2), float("nan")))
        with pytest.raises(ShapeError, match=r"\(C, H, W\)"):
            write_image(tmp_path / "a.png", torch.zeros(2, 3, 2, 2))
        with pytest.raises(ImageWriteError, match="does not exist"):
            write_image(tmp_path / "no" / "a.png", torch.zeros(3, 2, 2))
        assert os.listdir(tmp_path) == []


def _one_line_naming(err: BaseException, path) -> None:
    msg = str(err)
    assert "\n" not in msg
    assert str(path) in msg


class TestReadErrors:
    def test_text_renamed_png(self, tmp_path):
        p = tmp_path / "notes.png"
        p.write_text("this is not an image\n" * 20)
        with pytest.raises(ImageReadError) as ei:
            read_image(p)
        _one_line_naming(ei.value, p)

    def test_truncated_png(self, tmp_path, rng):
        good = write_image(tmp_path / "good.png", torch.rand(3, 64, 64, generator=rng), bits=16)
        p = tmp_path / "cut.png"
        p.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
        with pytest.raises(ImageReadError, match="truncated or corrupt") as ei:
            read_image(p)
        _one_line_naming(ei.value, p)

    def test_truncated_jpeg(self, tmp_path, rng):
        good = write_image(tmp_path / "good.jpg", torch.rand(3, 64, 80, generator=rng))
        p = tmp_path / "cut.jpg"
        p.write_bytes(good.read_bytes()[: good.stat().st_size * 2 // 3])
        with pytest.raises(ImageReadError, match="truncated or corrupt") as ei:
            read_image(p)
        _one_line_naming(ei.value, p)

    def test_missing_empty_folder_raw(self, tmp_path):
        with pytest.raises(MissingFileError, match="no such file") as ei:
            read_image(tmp_path / "nope.png")
        assert isinstance(ei.value, FileNotFoundError) and isinstance(ei.value, SrtorchError)
        (tmp_path / "empty.png").write_bytes(b"")
        with pytest.raises(ImageReadError, match="empty file"):
            read_image(tmp_path / "empty.png")
        with pytest.raises(ImageReadError, match="is a folder"):
            read_image(tmp_path)
        (tmp_path / "x.dng").write_bytes(b"II*\x00")
        with pytest.raises(ImageReadError, match="read_raw"):
            read_image(tmp_path / "x.dng")

    def test_max_pixels(self, tmp_path):
        p = write_image(tmp_path / "a.png", torch.zeros(3, 10, 10))
        with pytest.raises(ImageReadError, match="max_pixels=99"):
            read_image(p, max_pixels=99)
        assert read_image(p, max_pixels=100).shape == (3, 10, 10)

    def test_bad_dtype(self, tmp_path):
        p = write_image(tmp_path / "a.png", torch.zeros(3, 2, 2))
        with pytest.raises(ValueError, match="floating"):
            read_image(p, dtype=torch.int32)

    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(
        data=st.binary(min_size=1, max_size=400),
        ext=st.sampled_from([".png", ".jpg", ".tif", ".exr", ".hdr", ".bmp"]),
        magic=st.sampled_from([b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"II*\x00", b"#?RADIANCE\n"]),
    )
    def test_random_bytes_only_srtorch_errors(self, tmp_path, data, ext, magic):
        p = tmp_path / f"random{ext}"
        p.write_bytes(magic + data)
        try:
            img = read_image(p)
        except SrtorchError as e:
            assert "\n" not in str(e) and str(p) in str(e)
        else:  # a random file that happens to decode must still be a proper image
            assert img.ndim == 3 and img.dtype == torch.float32


class TestInfo:
    def test_exif_fields(self, tmp_path):
        import OpenImageIO as oiio

        p = str(tmp_path / "exif.jpg")
        spec = oiio.ImageSpec(8, 6, 3, "uint8")
        spec.attribute("ExposureTime", 0.008)
        spec.attribute("FNumber", 2.8)
        spec.attribute("Exif:PhotographicSensitivity", 400)
        spec.attribute("Make", "TestCam")
        out = oiio.ImageOutput.create(p)
        assert out.open(p, spec)
        out.write_image(np.zeros((6, 8, 3), np.uint8))
        out.close()
        info = read_image_info(p)
        assert info.exposure_s == pytest.approx(0.008)
        assert info.f_number == pytest.approx(2.8)
        assert info.iso == pytest.approx(400)
        assert info.make == "TestCam" and info.bit_depth == 8 and info.size_hw == (6, 8)

    def test_no_exif_is_none(self, tmp_path):
        info = read_image_info(write_image(tmp_path / "a.png", torch.zeros(3, 2, 2)))
        assert info.exposure_s is None and info.iso is None and info.f_number is None


@pytest.mark.cuda
def test_cuda_round_trip(tmp_path):
    x = (torch.arange(24, dtype=torch.float32).reshape(2, 3, 4) / 255).cuda()
    write_image(tmp_path / "c.png", x[:1])
    y = read_image(tmp_path / "c.png").to(x.device)
    assert y.device.type == "cuda" and torch.equal(y, x[:1])
