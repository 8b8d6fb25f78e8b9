"""A small, bounded EXIF/TIFF tag reader for TIFF-based raw files (DNG, NEF, CR2, ARW, PEF...).

OpenImageIO reads EXIF of most images, but not of every raw file (e.g. a lossless-JPEG
CinemaDNG it cannot open). This reader walks IFD0 and the EXIF sub-IFD of a TIFF-structured
file and returns camera make/model and exposure time, f-number and ISO where present. It
never raises on malformed data: it returns what it could read.
"""

from __future__ import annotations

import os
import struct
from typing import Any

__all__ = ["read_tiff_exif"]

_TAGS = {
    0x010F: "make",
    0x0110: "model",
    0xC614: "unique_camera_model",
    0x829A: "exposure_s",
    0x829D: "f_number",
    0x8827: "iso",
    0x8832: "recommended_exposure_index",
}
_EXIF_IFD = 0x8769
_SIZES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 7: 1, 9: 4, 10: 8, 11: 4, 12: 8, 13: 4}
_MAX_READ = 1 << 20  # tags live near the start of the file


def _value(data: bytes, en: str, typ: int, cnt: int, raw: bytes) -> Any:
    size = _SIZES.get(typ)
    if size is None or cnt == 0:
        return None
    n = size * cnt
    if n <= 4:
        buf = raw[:n]
    else:
        off = struct.unpack(en + "I", raw)[0]
        if off + n > len(data):
            return None
        buf = data[off : off + n]
    if typ == 2:
        return buf.split(b"\x00", 1)[0].decode("latin-1").strip() or None
    if typ in (5, 10):
        num, den = struct.unpack(en + ("II" if typ == 5 else "ii"), buf[:8])
        return num / den if den else None
    fmt = {1: "B", 3: "H", 4: "I", 7: "B", 9: "i", 11: "f", 12: "d", 13: "I"}[typ]
    return struct.unpack(en + fmt, buf[: struct.calcsize(fmt)])[0]


def _ifd(data: bytes, en: str, off: int) -> dict[int, Any]:
    out: dict[int, Any] = {}
    if off <= 0 or off + 2 > len(data):
        return out
    (n,) = struct.unpack(en + "H", data[off : off + 2])
    for i in range(min(n, 512)):
        e = off + 2 + 12 * i
        if e + 12 > len(data):
            break
        tag, typ, cnt = struct.unpack(en + "HHI", data[e : e + 8])
        if tag in _TAGS or tag == _EXIF_IFD:
            out[tag] = _value(data, en, typ, cnt, data[e + 8 : e + 12])
    return out


def read_tiff_exif(path: str | os.PathLike) -> dict[str, Any]:
    """Make, model, exposure time (s), f-number and ISO from a TIFF-structured file.

    Returns:
        A dict with the keys found among ``make``, ``model``, ``unique_camera_model``,
        ``exposure_s``, ``f_number``, ``iso``; zero values are dropped. Empty for a
        non-TIFF or unreadable file.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "not.dng"
        >>> _ = p.write_bytes(b"hello")
        >>> read_tiff_exif(p)
        {}
    """
    try:
        with open(path, "rb") as f:
            data = f.read(_MAX_READ)
    except OSError:
        return {}
    if len(data) < 8 or data[:4] not in (b"II*\x00", b"MM\x00*"):
        return {}
    en = "<" if data[:2] == b"II" else ">"
    try:
        ifd0 = _ifd(data, en, struct.unpack(en + "I", data[4:8])[0])
        tags = dict(ifd0)
        sub = ifd0.get(_EXIF_IFD)
        if isinstance(sub, int):
            for k, v in _ifd(data, en, sub).items():
                tags.setdefault(k, v)
    except (struct.error, ValueError, UnicodeDecodeError):
        return {}
    out: dict[str, Any] = {}
    for tag, name in _TAGS.items():
        v = tags.get(tag)
        if v is None or (isinstance(v, (int, float)) and not v > 0):
            continue
        out[name] = float(v) if name in ("exposure_s", "f_number", "iso") else v
    if "iso" not in out and "recommended_exposure_index" in out:
        out["iso"] = float(out["recommended_exposure_index"])
    out.pop("recommended_exposure_index", None)
    return out
