"""Radiance RGBE fallback reader: flat, RLE, odd headers, CR LF damage, and memorial.hdr."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from srtorch.io import ImageReadError, read_image, read_image_with_info
from srtorch.io.hdr_rgbe import decode_rgbe, read_rgbe, write_rgbe


def _rgbe_bytes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Random RGBE pixels with runs (so that RLE has both runs and literals)."""
    px = rng.integers(0, 256, size=(h, w, 4), dtype=np.uint8)
    px[..., 3] = rng.integers(120, 136, size=(h, w))
    px[:, w // 3 : w // 3 + 9] = px[:, w // 3 : w // 3 + 1]  # a run of 10 equal pixels
    return px


def _encode_rle(px: np.ndarray, header: bytes) -> bytes:
    """Reference new-style RLE encoder (runs of >= 4 equal bytes; literals up to 128)."""
    h, w, _ = px.shape
    out = bytearray(header + f"-Y {h} +X {w}\n".encode())
    for y in range(h):
        out += bytes([2, 2, w >> 8, w & 255])
        for c in range(4):
            row = px[y, :, c].tolist()
            x = 0
            while x < w:
                r = 1
                while x + r < w and r < 127 and row[x + r] == row[x]:
                    r += 1
                if r >= 4:
                    out += bytes([128 + r, row[x]])
                    x += r
                    continue
                start = x
                while x < w and x - start < 128:
                    r = 1
                    while x + r < w and r < 4 and row[x + r] == row[x]:
                        r += 1
                    if r >= 4:
                        break
                    x += 1
                out += bytes([x - start]) + bytes(row[start:x])
    return bytes(out)


HEADER = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=2.0\n\n"


class TestRGBE:
    def test_decode_rule(self):
        # m * 2**(e - 136); e = 0 means 0
        px = np.array([[[128, 64, 1, 129], [255, 0, 0, 0]]], np.uint8)
        assert decode_rgbe(px).tolist() == [[[1.0, 0.5, 1 / 128], [0.0, 0.0, 0.0]]]

    def test_flat_round_trip(self, tmp_path):
        x = np.array([[[0.5, 1.0, 2.0], [0.0, 0.0, 0.0], [4.0, 3.0, 0.25]]], np.float32)
        write_rgbe(tmp_path / "f.hdr", x)
        img = read_image(tmp_path / "f.hdr")
        assert img.shape == (3, 1, 3)
        assert torch.equal(img, torch.from_numpy(x).permute(2, 0, 1))

    def test_rle_equals_flat(self, tmp_path):
        rng = np.random.default_rng(7)
        px = _rgbe_bytes(rng, 6, 40)
        (tmp_path / "r.hdr").write_bytes(_encode_rle(px, HEADER))
        got, meta = read_rgbe(tmp_path / "r.hdr")
        np.testing.assert_array_equal(got, decode_rgbe(px))
        assert meta["exposure_header"] == 2.0 and (meta["height"], meta["width"]) == (6, 40)

    def test_nonstandard_header_and_orientation(self, tmp_path):
        rng = np.random.default_rng(3)
        px = _rgbe_bytes(rng, 4, 12)
        head = b"VIEW= -vtv\n#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n"  # magic not on the first line
        data = _encode_rle(px, head).replace(b"-Y 4 +X 12", b"+Y 4 +X 12")  # bottom-to-top rows
        (tmp_path / "v.hdr").write_bytes(data)
        got, _ = read_rgbe(tmp_path / "v.hdr")
        np.testing.assert_array_equal(got, decode_rgbe(px)[::-1])

    def test_crlf_damage_repaired(self, tmp_path):
        rng = np.random.default_rng(11)
        px = _rgbe_bytes(rng, 8, 64)
        good = _encode_rle(px, HEADER)
        damaged = re.sub(rb"\r\n|\r|\n", b"\r\n", good)  # a text-mode copy: every CR / LF -> CR LF
        assert damaged != good
        (tmp_path / "d.hdr").write_bytes(damaged)
        img, info = read_image_with_info(tmp_path / "d.hdr")
        assert "CR LF" in info.attributes["srtorch:repaired"]
        truth = torch.from_numpy(decode_rgbe(px)).permute(2, 0, 1)
        same = (img == truth).all(0).float().mean()
        ambiguous = torch.from_numpy(np.isin(px, (10, 13)).any(-1)).float().mean()
        assert same >= 1 - ambiguous - 1e-6  # exact except pixels holding a lone CR/LF byte
        assert same > 0.9

    def test_errors(self, tmp_path):
        (tmp_path / "t.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 2 +X 2\n" + bytes(16))
        with pytest.raises(ImageReadError, match="unsupported Radiance pixel format"):
            read_image(tmp_path / "t.hdr")
        good = _encode_rle(_rgbe_bytes(np.random.default_rng(0), 4, 16), HEADER)
        (tmp_path / "cut.hdr").write_bytes(good[: len(good) // 2])
        with pytest.raises(ImageReadError, match=r"cut\.hdr") as ei:
            read_image(tmp_path / "cut.hdr")
        assert "\n" not in str(ei.value)
        (tmp_path / "big.hdr").write_bytes(b"#?RADIANCE\n\n-Y 100000 +X 100000\n")
        with pytest.raises(ImageReadError, match="max_pixels"):
            read_image(tmp_path / "big.hdr")


def _spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ra = a.argsort().argsort().double()
    rb = b.argsort().argsort().double()
    return float(torch.corrcoef(torch.stack([ra, rb]))[0, 1])


@pytest.mark.data
def test_memorial_hdr_loads_and_is_plausible(data_dir):
    d = data_dir / "hdr_memorial"
    rad, info = read_image_with_info(d / "memorial.hdr")
    assert rad.shape == (3, 768, 512) and info.is_float
    assert "CR LF" in info.attributes["srtorch:repaired"]  # this copy went through a text-mode transfer
    assert bool(torch.isfinite(rad).all()) and float(rad.min()) >= 0
    assert float((rad > 0).float().mean()) > 0.999
    assert 50 < float(rad.max()) < 5000 and 1e-3 < float(rad.median()) < 1
    # radiance is monotone in the pixel values of a well-exposed photograph of the stack (1 s)
    png = read_image(d / "memorial0066.png")
    for c, rho_min in [(0, 0.95), (1, 0.95), (2, 0.85)]:
        m = (png[c] > 0.1) & (png[c] < 0.9)
        assert _spearman(rad[c][m], png[c][m]) > rho_min
