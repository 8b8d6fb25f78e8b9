"""Burst loading: real bursts, sorting, exposure overrides, and one-line errors naming the file."""

from __future__ import annotations

import os

import pytest
import torch

from srtorch.core.checks import BurstError, SrtorchError
from srtorch.io import (
    Burst,
    ImageReadError,
    MissingFileError,
    describe_burst,
    load_burst,
    read_exposure_table,
    write_image,
)


def _frames(folder, names, shape=(3, 4, 6), bits=8):
    for i, n in enumerate(names):
        write_image(folder / n, torch.full(shape, (i + 1) / 10), bits=bits)


def _one_line_naming(err: BaseException, path) -> None:
    assert "\n" not in str(err) and str(path) in str(err)


class TestBurstType:
    def test_smoke(self):
        b = Burst(torch.zeros(2, 1, 4, 6), cfa="rggb")
        assert b.cfa == "RGGB" and b.is_raw and b.exposure_s == [None, None] and len(b) == 2
        assert b.to_batch().shape == (1, 2, 1, 4, 6)
        assert b.to(torch.float64).frames.dtype == torch.float64

    def test_exception(self):
        with pytest.raises(SrtorchError, match=r"\(N, C, H, W\)"):
            Burst(torch.zeros(1, 4, 6))
        with pytest.raises(BurstError, match="exposure_s has 1 entries for 2 frames"):
            Burst(torch.zeros(2, 3, 4, 6), exposure_s=[0.1])
        with pytest.raises(BurstError, match="1 channel"):
            Burst(torch.zeros(2, 3, 4, 6), cfa="RGGB")
        with pytest.raises(BurstError, match="exposure time unknown"):
            Burst(torch.zeros(2, 3, 4, 6), exposure_s=[0.1, None]).exposure_tensor()


class TestLoadBurst:
    def test_folder_natural_sort(self, tmp_path):
        _frames(tmp_path, ["f10.png", "f2.png", "f1.png"])
        (tmp_path / "notes.txt").write_text("ignored")
        b = Burst.from_folder(tmp_path)
        assert [os.path.basename(p) for p in b.paths] == ["f1.png", "f2.png", "f10.png"]
        # f1 was written third (value 0.3), f2 second (0.2), f10 first (0.1)
        assert b.frames[:, 0, 0, 0].tolist() == pytest.approx([0.3, 0.2, 0.1], abs=1 / 255)
        assert b.frames.shape == (3, 3, 4, 6) and b.cfa is None

    def test_list_order_and_sort_false(self, tmp_path):
        _frames(tmp_path, ["b.png", "a.png"])
        files = [tmp_path / "b.png", tmp_path / "a.png"]
        assert [os.path.basename(p) for p in load_burst(files).paths] == ["a.png", "b.png"]
        assert [os.path.basename(p) for p in Burst.from_files(files, sort=False).paths] == ["b.png", "a.png"]

    def test_exposure_override(self, tmp_path):
        _frames(tmp_path, ["x1.png", "x2.png"])
        assert load_burst(tmp_path, exposure_s=[0.5, 0.25]).exposure_s == [0.5, 0.25]
        (tmp_path / "list.txt").write_text("# name t\nx2.png 0.125\n")
        b = load_burst(tmp_path, exposure_s=read_exposure_table(tmp_path / "list.txt"))
        assert b.exposure_s == [None, 0.125] and b.metadata[1]["exposure_s"] == 0.125
        with pytest.raises(BurstError, match="exposure_s has 3 values for 2 frames"):
            load_burst(tmp_path, exposure_s=[1, 2, 3])
        with pytest.raises(BurstError, match="must be positive"):
            load_burst(tmp_path, exposure_s=[1, 0])

    def test_mismatched_size(self, tmp_path):
        _frames(tmp_path, ["a.png", "b.png"])
        odd = tmp_path / "c.png"
        write_image(odd, torch.zeros(3, 4, 7))
        with pytest.raises(BurstError, match="size 7x4 differs from 6x4") as ei:
            load_burst(tmp_path)
        _one_line_naming(ei.value, odd)
        with pytest.raises(BurstError, match="size 7x4 differs"):
            describe_burst(tmp_path)

    def test_mismatched_channels(self, tmp_path):
        _frames(tmp_path, ["a.png"])
        grey = tmp_path / "b.png"
        write_image(grey, torch.zeros(1, 4, 6))
        with pytest.raises(BurstError, match="channel count 1 differs from 3") as ei:
            load_burst(tmp_path)
        _one_line_naming(ei.value, grey)

    def test_mixed_float_and_integer(self, tmp_path):
        _frames(tmp_path, ["a.png"])
        write_image(tmp_path / "b.exr", torch.zeros(3, 4, 6))
        with pytest.raises(BurstError, match="sample type"):
            load_burst(tmp_path)

    def test_empty_inputs(self, tmp_path):
        with pytest.raises(BurstError, match="empty list of frames"):
            load_burst([])
        (tmp_path / "readme.txt").write_text("no images here")
        with pytest.raises(BurstError, match="no image or raw files") as ei:
            load_burst(tmp_path)
        _one_line_naming(ei.value, tmp_path)

    def test_min_frames(self, tmp_path):
        _frames(tmp_path, ["only.png"])
        assert load_burst(tmp_path).n_frames == 1
        with pytest.raises(BurstError, match="burst has 1 frame; at least 2 needed"):
            load_burst(tmp_path, min_frames=2)

    def test_missing_and_bad_files(self, tmp_path):
        _frames(tmp_path, ["a.png"])
        with pytest.raises(MissingFileError, match="gone.png"):
            load_burst([tmp_path / "a.png", tmp_path / "gone.png"])
        fake = tmp_path / "b.png"
        fake.write_text("just text, renamed")
        with pytest.raises(ImageReadError) as ei:
            load_burst(tmp_path)
        _one_line_naming(ei.value, fake)

    def test_mixed_raw_and_image(self, tmp_path):
        _frames(tmp_path, ["a.png"])
        (tmp_path / "b.dng").write_bytes(b"II*\x00" + bytes(100))
        with pytest.raises(BurstError, match="cannot mix raw and non-raw"):
            load_burst(tmp_path)

    def test_max_bytes(self, tmp_path):
        _frames(tmp_path, ["a.png", "b.png"])
        with pytest.raises(BurstError, match="max_bytes"):
            load_burst(tmp_path, max_bytes=100)
        with pytest.raises(ImageReadError, match="max_pixels"):
            load_burst(tmp_path, max_pixels=10)


@pytest.mark.data
class TestRealBursts:
    def test_phone_burst(self, data_dir):
        b = load_burst(data_dir / "burst_hdrplus_static", min_frames=2)
        assert b.frames.shape == (7, 3, 1200, 1600) and b.frames.dtype == torch.float32
        assert [os.path.basename(p) for p in b.paths] == [f"frame-{i:03d}.jpg" for i in range(7)]
        assert b.to_batch().shape == (1, 7, 3, 1200, 1600)
        assert 0 <= float(b.frames.min()) and float(b.frames.max()) <= 1

    def test_memorial_stack_with_exposures(self, data_dir):
        d = data_dir / "hdr_memorial"
        table = read_exposure_table(d / "image_list.txt")
        b = load_burst(d, exposure_s=table, extensions=["png"])
        assert b.frames.shape == (16, 3, 768, 512)
        assert b.exposure_s == [32 / 2**k for k in range(16)]
        med = b.frames.flatten(1).median(dim=1).values
        assert bool((med[:9] > med[1:10]).all())  # longer exposure, brighter frame (the darkest
        assert bool((med[:-1] >= med[1:] - 4 / 255).all())  # ones are flat at the film's base level)
        with pytest.raises(BurstError, match="sample type"):  # memorial.hdr is float, the PNGs are not
            load_burst(d)

    def test_raw_burst(self, data_dir, tmp_path):
        src = data_dir / "raw_dng" / "canon_eos_kiss_x4_colorchart.dng"
        for n in ("r1.dng", "r2.dng"):
            (tmp_path / n).symlink_to(src)
        b = load_burst(tmp_path)
        assert b.cfa == "RGGB" and b.frames.shape == (2, 1, 1156, 1734)
        assert b.metadata[0]["black_level"] == (2056.0,) * 4
        with pytest.raises(BurstError, match="size"):
            load_burst(sorted((data_dir / "raw_dng").glob("*.dng")))

    def test_truncated_dng_in_burst(self, data_dir, tmp_path):
        src = (data_dir / "raw_dng" / "canon_eos_kiss_x4_colorchart.dng").read_bytes()
        (tmp_path / "a.dng").write_bytes(src)
        cut = tmp_path / "b.dng"
        cut.write_bytes(src[: len(src) * 3 // 4])
        with pytest.raises(ImageReadError, match="truncated") as ei:
            load_burst(tmp_path)
        _one_line_naming(ei.value, cut)


@pytest.mark.cuda
def test_burst_to_cuda(tmp_path):
    _frames(tmp_path, ["a.png", "b.png"])
    b = load_burst(tmp_path).to("cuda")
    assert b.frames.device.type == "cuda" and b.to_batch().shape == (1, 2, 3, 4, 6)
