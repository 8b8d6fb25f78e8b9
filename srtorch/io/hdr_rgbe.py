"""A small Radiance RGBE (``.hdr`` / ``.pic``) reader, used when OpenImageIO cannot read a file.

Some classic HDR images (e.g. Debevec's ``memorial.hdr``) put other header lines
(``VIEW=...``) before the ``#?RADIANCE`` magic, which common readers reject. This
reader accepts any header that contains the magic or a ``FORMAT=32-bit_rle_rgbe``
line, decodes flat and new-style run-length encoded scanlines, and converts RGBE
to floats with the rgbe.c / OpenImageIO rule ``value = mantissa * 2**(exponent - 136)``
(0 when the exponent byte is 0).

References:
    G. Ward, "Real pixels", Graphics Gems II, 1991, 80-83 (the RGBE encoding);
    Radiance file formats, ``color.c`` / ``rgbe.c``.
"""

from __future__ import annotations

import os

import numpy as np

from srtorch.io.errors import ImageReadError

__all__ = ["decode_rgbe", "read_rgbe", "write_rgbe"]

_MAX_HEADER = 1 << 16


def decode_rgbe(rgbe: np.ndarray) -> np.ndarray:
    """Convert ``(..., 4)`` uint8 RGBE to ``(..., 3)`` float32 (``m * 2**(e-136)``, 0 where ``e == 0``).

    Example:
        >>> decode_rgbe(np.array([[128, 64, 0, 129]], dtype=np.uint8)).tolist()
        [[1.0, 0.5, 0.0]]
    """
    e = rgbe[..., 3].astype(np.int32)
    m = rgbe[..., :3].astype(np.float32)
    out = np.ldexp(m, (e - 136)[..., None])
    out[e == 0] = 0.0
    return out.astype(np.float32, copy=False)


def _parse_header(data: bytes, path: str) -> tuple[dict, int, int, str, int]:
    end = data.find(b"\n\n", 0, _MAX_HEADER)
    end_crlf = data.find(b"\r\n\r\n", 0, _MAX_HEADER)
    if end < 0 and end_crlf < 0:
        raise ImageReadError(f"{path}: not a Radiance RGBE file (no header end found)")
    if end_crlf >= 0 and (end < 0 or end_crlf < end):
        head, pos = data[:end_crlf], end_crlf + 4
    else:
        head, pos = data[:end], end + 2
    lines = [ln.strip() for ln in head.decode("latin-1").splitlines()]
    meta: dict = {"header": [ln for ln in lines if ln]}
    magic = any(ln.startswith(("#?RADIANCE", "#?RGBE")) for ln in lines)
    fmt = None
    exposure = 1.0
    for ln in lines:
        if ln.startswith("FORMAT="):
            fmt = ln[7:].strip()
        elif ln.startswith("EXPOSURE="):
            try:
                exposure *= float(ln[9:])
            except ValueError:
                pass
    if not magic and fmt is None:
        raise ImageReadError(f"{path}: not a Radiance RGBE file (no #?RADIANCE magic nor FORMAT line)")
    if fmt not in (None, "32-bit_rle_rgbe"):
        raise ImageReadError(f"{path}: unsupported Radiance pixel format {fmt!r} (only 32-bit_rle_rgbe)")
    meta["exposure_header"] = exposure
    eol = data.find(b"\n", pos, pos + 256)
    if eol < 0:
        raise ImageReadError(f"{path}: truncated Radiance file (no resolution line)")
    res = data[pos:eol].decode("latin-1").split()
    if len(res) != 4 or res[0][1:] != "Y" or res[2][1:] != "X" or res[0][0] not in "+-" or res[2][0] not in "+-":
        raise ImageReadError(f"{path}: unsupported Radiance resolution line {' '.join(res)!r}")
    try:
        h, w = int(res[1]), int(res[3])
    except ValueError:
        raise ImageReadError(f"{path}: bad Radiance resolution line {' '.join(res)!r}") from None
    if h <= 0 or w <= 0:
        raise ImageReadError(f"{path}: bad Radiance image size {w}x{h}")
    return meta, h, w, res[0][0] + res[2][0], eol + 1


def read_rgbe(
    path: str | os.PathLike, *, max_pixels: int | None = None, header_only: bool = False
) -> tuple[np.ndarray | None, dict]:
    """Read a Radiance RGBE file into a ``(H, W, 3)`` float32 array of linear radiance.

    Args:
        path: the ``.hdr`` file.
        max_pixels: refuse images with more than this many pixels (``H * W``) before decoding.
        header_only: return ``(None, meta)`` after parsing the header.

    Returns:
        ``(pixels, meta)``; ``meta`` has ``width``, ``height``, ``exposure_header`` (the product of
        ``EXPOSURE=`` lines; pixels are *not* divided by it, as in other readers) and ``header``.

    Raises:
        ImageReadError: not an RGBE file, unsupported variant (XYZE, old-style RLE), truncated data.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "t.hdr"
        >>> write_rgbe(p, np.full((2, 3, 3), 0.5, dtype=np.float32))
        >>> read_rgbe(p)[0][0, 0].tolist()
        [0.5, 0.5, 0.5]
    """
    p = os.fspath(path)
    with open(p, "rb") as f:
        data = f.read()
    meta, h, w, orient, pos = _parse_header(data, p)
    meta.update(width=w, height=h)
    if max_pixels is not None and h * w > max_pixels:
        raise ImageReadError(f"{p}: image of {w}x{h} pixels exceeds max_pixels={max_pixels}")
    if header_only:
        return None, meta
    out = np.empty((h, 4, w), dtype=np.uint8)  # per scanline: 4 planes (new-style RLE order)
    n = len(data)
    flat_rows: list[tuple[int, int]] = []  # (row, byte offset) of flat scanlines, decoded after
    for y in range(h):
        if pos + 4 > n:
            raise ImageReadError(f"{p}: truncated Radiance data at scanline {y} of {h}")
        b0, b1, b2, b3 = data[pos], data[pos + 1], data[pos + 2], data[pos + 3]
        if 8 <= w < 32768 and b0 == 2 and b1 == 2 and not (b2 & 0x80):
            if (b2 << 8) | b3 != w:
                raise ImageReadError(f"{p}: corrupt RLE scanline {y} (length {(b2 << 8) | b3} != width {w})")
            pos += 4
            row = out[y]
            for c in range(4):
                plane = row[c]
                x = 0
                while x < w:
                    if pos >= n:
                        raise ImageReadError(f"{p}: truncated Radiance data at scanline {y} of {h}")
                    cnt = data[pos]
                    if cnt > 128:
                        cnt -= 128
                        if x + cnt > w or pos + 1 >= n:
                            raise ImageReadError(f"{p}: corrupt RLE run in scanline {y}")
                        plane[x : x + cnt] = data[pos + 1]
                        pos += 2
                    else:
                        if cnt == 0 or x + cnt > w or pos + 1 + cnt > n:
                            raise ImageReadError(f"{p}: corrupt or truncated RLE data in scanline {y}")
                        plane[x : x + cnt] = np.frombuffer(data, np.uint8, cnt, pos + 1)
                        pos += 1 + cnt
                    x += cnt
        else:
            if b0 == 1 and b1 == 1 and b2 == 1:
                raise ImageReadError(f"{p}: old-style Radiance RLE is not supported")
            if pos + 4 * w > n:
                raise ImageReadError(f"{p}: truncated Radiance data at scanline {y} of {h}")
            flat_rows.append((y, pos))
            pos += 4 * w
    if flat_rows:
        rows = np.array([r for r, _ in flat_rows])
        offs = np.array([o for _, o in flat_rows])
        buf = np.frombuffer(data, np.uint8)
        idx = offs[:, None] + np.arange(4 * w)[None, :]
        out[rows] = buf[idx].reshape(len(rows), w, 4).transpose(0, 2, 1)
    img = decode_rgbe(out.transpose(0, 2, 1))
    if orient[0] == "+":
        img = img[::-1]
    if orient[1] == "-":
        img = img[:, ::-1]
    return np.ascontiguousarray(img), meta


def write_rgbe(path: str | os.PathLike, img_hwc: np.ndarray) -> None:
    """Write ``(H, W, 3)`` non-negative floats as a flat (uncompressed) RGBE file; for tests.

    Example:
        >>> import tempfile, pathlib
        >>> write_rgbe(pathlib.Path(tempfile.mkdtemp()) / "x.hdr", np.ones((1, 1, 3), np.float32))
    """
    a = np.asarray(img_hwc, dtype=np.float64)
    h, w, _ = a.shape
    mx = a.max(axis=2)
    mant, ex = np.frexp(mx)
    ok = mx > 1e-32
    scale = np.where(ok, mant * 256.0 / np.where(ok, mx, 1.0), 0.0)
    rgbe = np.zeros((h, w, 4), np.uint8)
    rgbe[..., :3] = np.clip(np.floor(a * scale[..., None]), 0, 255).astype(np.uint8)
    rgbe[..., 3] = np.where(ok, ex + 128, 0).astype(np.uint8)
    with open(path, "wb") as f:
        f.write(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + f"-Y {h} +X {w}\n".encode() + rgbe.tobytes())
