"""A small Radiance RGBE (``.hdr`` / ``.pic``) reader, used when OpenImageIO cannot read a file.

Some classic HDR images (e.g. Debevec's ``memorial.hdr``) put other header lines
(``VIEW=...``) before the ``#?RADIANCE`` magic, which common readers reject. This
reader accepts any header that contains the magic or a ``FORMAT=32-bit_rle_rgbe``
line, decodes flat and new-style run-length encoded scanlines, and converts RGBE
to floats with the rgbe.c / OpenImageIO rule ``value = mantissa * 2**(exponent - 136)``
(0 when the exponent byte is 0).

Line-ending damage: a copy of ``memorial.hdr`` that went through a text-mode transfer has
every CR (``0x0d``) and LF (``0x0a``) byte of its binary data replaced by the pair CR LF.
When a file fails to decode and its data shows that signature (every CR followed by LF
and every LF preceded by CR), :func:`read_rgbe` undoes it. The run-length structure (each
plane of each scanline sums to the width; scanlines start with the ``2 2 hi lo`` marker)
decides which pairs were a single CR, a single LF or a real CR LF pair (depth-first search
with memoised dead ends). A data byte that was a lone CR or LF (13 or 10, which the damage
made indistinguishable) takes the value nearest the mean of its left/right neighbours in
the same plane, and where a literal held real CR LF pairs the smoothest placement is taken.
``meta["repaired"]`` then says so. The result is exact except for those ambiguous bytes
(small mantissas: on ``memorial.hdr`` mostly dark blue values).

References:
    G. Ward, "Real pixels", Graphics Gems II, 1991, 80-83 (the RGBE encoding);
    Radiance file formats, ``color.c`` / ``rgbe.c``.
"""

from __future__ import annotations

import hashlib
import itertools
import os

import numpy as np

from srtorch.io.errors import ImageReadError

__all__ = ["decode_rgbe", "read_rgbe", "write_rgbe"]

_MAX_HEADER = 1 << 16
_REPAIRED: dict[str, np.ndarray] = {}  # sha1 of a damaged file -> repaired RGBE planes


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
    if (
        len(res) != 4
        or res[0][1:] != "Y"
        or res[2][1:] != "X"
        or res[0][0] not in "+-"
        or res[2][0] not in "+-"
    ):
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
    try:
        out = _decode_standard(data, pos, h, w, p)
    except ImageReadError as err:
        body = data[pos:]
        n_cr, n_lf, n_crlf = body.count(b"\r"), body.count(b"\n"), body.count(b"\r\n")
        if not (n_crlf > 0 and n_cr == n_lf == n_crlf):
            raise
        key = hashlib.sha1(data).hexdigest()
        out = _REPAIRED.get(key)
        if out is None:  # the repair takes seconds: keep the last few results for this process
            out = _decode_crlf_damaged(data, pos, h, w)
            if out is not None:
                _REPAIRED[key] = out
                while len(_REPAIRED) > 2:
                    _REPAIRED.pop(next(iter(_REPAIRED)))
        if out is not None:
            out = out.copy()
        if out is None:
            raise ImageReadError(
                f"{p}: corrupt RLE data; CR LF line-ending damage repair failed too"
            ) from err
        meta["repaired"] = f"undid text-mode CR LF damage ({n_crlf} CR LF pairs in the pixel data)"
    img = decode_rgbe(out.transpose(0, 2, 1))
    if orient[0] == "+":
        img = img[::-1]
    if orient[1] == "-":
        img = img[:, ::-1]
    return np.ascontiguousarray(img), meta


def _decode_standard(data: bytes, pos: int, h: int, w: int, p: str) -> np.ndarray:
    """Flat and new-style RLE scanlines -> ``(H, 4, W)`` uint8 planes."""
    out = np.empty((h, 4, w), dtype=np.uint8)
    n = len(data)
    flat_rows: list[tuple[int, int]] = []  # (row, byte offset) of flat scanlines, gathered at the end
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
    return out


_CR, _LF = 13, 10


def _expand(sym: list, s: int, m: int, d: int, split: bool) -> list:
    """Original bytes of symbols ``s..s+m-1`` when ``d`` of the ambiguous ones were CR LF pairs
    (and, if ``split``, the last one is a CR LF pair of which only the CR is used here).

    Which ``d`` were pairs is not decided by the run-length structure; the choice with the
    smoothest byte sequence (least sum of absolute differences) is taken, among at most 256.
    """
    out = sym[s : s + m]
    if d == 0 and not split:
        return out
    tail = [_CR] if split else []
    body = out[:-1] if split else out
    amb = [i for i, v in enumerate(body) if v == -1]

    def build(pairs: tuple) -> list:
        res: list = []
        ps = set(pairs)
        for i, v in enumerate(body):
            if i in ps:
                res += [_CR, _LF]
            else:
                res.append(v)
        return res + tail

    if d == 0:
        return build(())
    best, best_cost = None, None
    for k, pairs in enumerate(itertools.combinations(amb, d)):
        if k >= 256:
            break
        cand = build(pairs)
        arr = np.array(cand, np.float32)
        arr[arr < 0] = 11.5
        cost = float(np.abs(np.diff(arr)).sum())
        if best_cost is None or cost < best_cost:
            best, best_cost = cand, cost
    return best


def _line_search(sym: list, acum: list, s0: int, w: int, last: bool) -> tuple[int, list] | None:
    """Decode one RLE scanline of CR LF-damaged data, in symbol space, by depth-first search.

    ``sym`` holds one symbol per byte of the damaged data, with each CR LF pair as one symbol -1:
    originally a lone CR (13), a lone LF (10) or the pair CR LF. ``acum`` is the prefix count of
    -1 symbols. Each plane must fill exactly ``w`` pixels and the next scanline must start with
    its marker; failed states ``(symbol, pending LF, plane, x)`` are memoised. Single-byte readings
    are tried first. Returns the next symbol index and fragments ``(plane, x, values)`` where a
    lone CR/LF data byte is -1.
    """
    n = len(sym)

    def read(s: int, pe: int | None, count: bool) -> list:
        if pe is not None:
            return [(pe, s, None)]
        if s >= n:
            return []
        v = sym[s]
        if v != -1:
            return [(v, s + 1, None)]
        if count:
            return [(_CR, s + 1, None), (_LF, s + 1, None), (_CR, s + 1, _LF)]
        return [(-1, s + 1, None), (_CR, s + 1, _LF)]

    def literal(s: int, pe: int | None, cnt: int) -> list:
        head: list = []
        if pe is not None:
            head, cnt = [pe], cnt - 1
        out = []
        base = acum[s]
        for m in range(min(cnt, n - s), -1, -1):  # whole symbols, d of them CR LF pairs
            d = cnt - m
            if d > acum[s + m] - base:
                break
            out.append(((s + m, None), (s, m, d, False, head)))
        for m in range(min(cnt, n - s), 0, -1):  # ... and a last CR LF pair split after its CR
            d = cnt - m
            if d > acum[s + m - 1] - base:
                break
            if sym[s + m - 1] == -1:
                out.append(((s + m, _LF), (s, m, d, True, head)))
        return out

    def options(state: tuple) -> list:
        s, pe, c, x = state
        out = []
        for cnt, s1, pe1 in read(s, pe, True):
            if cnt > 128:
                r = cnt - 128
                if x + r <= w:
                    for v, s2, pe2 in read(s1, pe1, False):
                        out.append(((s2, pe2, c, x + r), (c, x, [v] * r)))
            elif 0 < cnt and x + cnt <= w:
                for (s2, pe2), lit in literal(s1, pe1, cnt):
                    out.append(((s2, pe2, c, x + cnt), (c, x, lit)))
        return out

    def normal(state: tuple) -> tuple:
        s, pe, c, x = state
        while x == w and c < 4:
            c, x = c + 1, 0
        return (s, pe, c, x)

    failed: set = set()  # choice points all of whose continuations failed
    stack: list = []  # choice points: (len(path), state, iterator over the other options)
    path: list = []
    state = (s0, None, 0, 0)
    while True:
        s, pe, c, x = normal(state)
        nxt = None
        if c == 4:
            if pe is None and (last or (s + 1 < n and sym[s] == 2 and sym[s + 1] == 2)):
                break
        elif pe is None and s < n and sym[s] != -1:  # fast path: an unambiguous token
            v = sym[s]
            if v > 128:
                r = v - 128
                if x + r <= w and s + 1 < n:
                    if sym[s + 1] != -1:
                        nxt = ((s + 2, None, c, x + r), (c, x, [sym[s + 1]] * r))
            elif v and x + v <= w and s + 1 + v <= n:
                if acum[s + 1 + v] == acum[s + 1]:
                    nxt = ((s + 1 + v, None, c, x + v), (c, x, sym[s + 1 : s + 1 + v]))
            else:
                v = 0  # a count that cannot fit: dead end
            if nxt is None and v:
                nxt = 0  # ambiguous data inside the token: enumerate below
        else:
            nxt = 0
        if nxt == 0:
            key = (s, pe, c, x)
            opts = [] if key in failed else options(key)
            nxt = opts[0] if opts else None
            if len(opts) > 1:
                stack.append((len(path), key, iter(opts[1:])))
            elif not opts:
                failed.add(key)
        if nxt is not None:
            path.append(nxt[1])
            state = nxt[0]
            continue
        while stack:  # backtrack to the latest choice point with an option left
            plen, key, it = stack[-1]
            alt = next(it, None)
            if alt is None:
                failed.add(key)
                stack.pop()
                continue
            del path[plen:]
            path.append(alt[1])
            state = alt[0]
            break
        else:
            return None
    frags = []
    for c, x, v in path:
        if isinstance(v, tuple):
            ss, m, d, split, head = v
            v = head + _expand(sym, ss, m, d, split)
        frags.append((c, x, v))
    return s, frags


def _decode_crlf_damaged(data: bytes, pos: int, h: int, w: int) -> np.ndarray | None:
    if not 8 <= w < 32768:
        return None
    planes = np.zeros((h, 4, w), np.int16)
    marker = [2, 2, w >> 8, w & 255]
    b = np.frombuffer(data, np.uint8, offset=pos)
    pair = np.flatnonzero((b[:-1] == _CR) & (b[1:] == _LF))
    keep = np.ones(len(b), bool)
    keep[pair + 1] = False
    vals = b.astype(np.int16)
    vals[pair] = -1
    symv = vals[keep]
    sym = symv.tolist()  # one symbol per byte, each CR LF pair one symbol (-1)
    acum = np.concatenate([[0], np.cumsum(symv == -1)]).tolist()
    s = 0
    for y in range(h):
        if sym[s : s + 4] != marker:
            return None
        r = _line_search(sym, acum, s + 4, w, y == h - 1)
        if r is None:
            return None
        s, frags = r
        row = planes[y]
        for c, x, v in frags:
            row[c, x : x + len(v)] = v
    amb = planes < 0
    if amb.any():  # a lone CR or LF data byte: 13 or 10, whichever is nearer the neighbours' mean
        f = planes.astype(np.float32)
        f[amb] = np.nan
        left = np.pad(f[..., :-1], ((0, 0), (0, 0), (1, 0)), constant_values=np.nan)
        right = np.pad(f[..., 1:], ((0, 0), (0, 0), (0, 1)), constant_values=np.nan)
        both = np.stack([left, right])
        cnt = (~np.isnan(both)).sum(0)
        mean = np.where(cnt > 0, np.nansum(both, 0) / np.maximum(cnt, 1), 11.5)
        planes[amb] = np.where(mean[amb] >= 11.5, _CR, _LF)
    return planes.astype(np.uint8)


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
