"""A burst of frames of one scene, and loading it from files or a folder.

Convention:
    ``Burst.frames`` is ``(N, C, H, W)`` float (``to_batch()`` gives ``(1, N, C, H, W)``).
    Image frames are in [0, 1] (8/16-bit files) or as stored (EXR/HDR); raw frames are
    ``(N, 1, H, W)`` mosaics normalised by black/white levels, with ``cfa`` naming the
    top-left 2x2 block. Frames are sorted by natural order of their file names
    (``frame-2`` before ``frame-10``) unless ``sort=False``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from srtorch.core.checks import BurstError, check_shape
from srtorch.io.errors import MissingFileError
from srtorch.io.image import DEFAULT_MAX_PIXELS, IMAGE_EXTENSIONS, RAW_EXTENSIONS

__all__ = ["DEFAULT_MAX_BYTES", "Burst", "describe_burst", "load_burst", "natural_key", "read_exposure_table"]

#: Default limit on the memory of a loaded burst (``N * C * H * W * itemsize``), checked before allocating.
DEFAULT_MAX_BYTES = 8 << 30


def natural_key(path: str | os.PathLike) -> tuple:
    """Sort key: file name with digit runs compared as numbers, then the full path.

    Example:
        >>> sorted(["f10.png", "f2.png", "F1.png"], key=natural_key)
        ['F1.png', 'f2.png', 'f10.png']
    """
    p = os.fspath(path)
    parts = re.split(r"(\d+)", os.path.basename(p))
    key = tuple((0, int(t), t) if t.isdigit() else (1, t.lower(), t) for t in parts if t)
    return (key, p)


@dataclass
class Burst:
    """Frames of one scene with their exposure times, CFA pattern and per-frame metadata.

    Attributes:
        frames: ``(N, C, H, W)`` float tensor.
        exposure_s: exposure time of each frame in seconds, ``None`` where unknown.
        cfa: CFA pattern (``"RGGB"``...) for raw bursts, ``None`` for demosaicked images.
        metadata: one dict per frame (header fields: size, bit depth, levels, EXIF...).
        paths: the file of each frame (empty strings for in-memory bursts).

    Example:
        >>> b = Burst(torch.zeros(3, 1, 4, 6), exposure_s=[0.01, 0.02, None])
        >>> b.n_frames, b.size_hw, b.to_batch().shape
        (3, (4, 6), torch.Size([1, 3, 1, 4, 6]))
    """

    frames: torch.Tensor
    exposure_s: list[float | None] = field(default_factory=list)
    cfa: str | None = None
    metadata: list[dict[str, Any]] = field(default_factory=list)
    paths: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        check_shape(self.frames, "N C H W", name="Burst.frames")
        n = self.frames.shape[0]
        if n == 0:
            raise BurstError("a burst needs at least one frame, got N = 0")
        if not self.exposure_s:
            self.exposure_s = [None] * n
        if not self.metadata:
            self.metadata = [{} for _ in range(n)]
        if not self.paths:
            self.paths = [""] * n
        for name in ("exposure_s", "metadata", "paths"):
            if len(getattr(self, name)) != n:
                raise BurstError(f"Burst.{name} has {len(getattr(self, name))} entries for {n} frames")
        if self.cfa is not None:
            from srtorch.core.cfa import check_cfa

            self.cfa = check_cfa(self.cfa)
            if self.frames.shape[1] != 1:
                raise BurstError(
                    f"a raw (CFA {self.cfa}) burst must have 1 channel, got {self.frames.shape[1]}"
                )

    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return int(self.frames.shape[0])

    @property
    def channels(self) -> int:
        """Channels C (1 for a raw mosaic)."""
        return int(self.frames.shape[1])

    @property
    def size_hw(self) -> tuple[int, int]:
        """``(h, w)`` of each frame."""
        return (int(self.frames.shape[2]), int(self.frames.shape[3]))

    @property
    def is_raw(self) -> bool:
        """Whether the frames are CFA mosaics."""
        return self.cfa is not None

    def __len__(self) -> int:
        return self.n_frames

    def to_batch(self) -> torch.Tensor:
        """The frames as a ``(1, N, C, H, W)`` batch (a view)."""
        return self.frames[None]

    def exposure_tensor(self) -> torch.Tensor:
        """Exposure times as a ``(N,)`` tensor with the frames' dtype and device.

        Raises:
            BurstError: some exposure time is unknown (give ``exposure_s=`` to :func:`load_burst`).
        """
        missing = [p or str(i) for i, (p, t) in enumerate(zip(self.paths, self.exposure_s)) if t is None]
        if missing:
            raise BurstError(
                f"{missing[0]}: exposure time unknown ({len(missing)} of {self.n_frames} frames); "
                "pass exposure_s= to load_burst"
            )
        return torch.tensor(self.exposure_s, dtype=self.frames.dtype, device=self.frames.device)

    def to(self, *args: Any, **kwargs: Any) -> Burst:
        """A copy with ``frames.to(*args, **kwargs)`` (device and/or dtype)."""
        return Burst(
            self.frames.to(*args, **kwargs),
            list(self.exposure_s),
            self.cfa,
            [dict(m) for m in self.metadata],
            list(self.paths),
        )

    def summary(self) -> dict[str, Any]:
        """JSON-friendly description (no pixels)."""
        return {
            "n_frames": self.n_frames,
            "channels": self.channels,
            "size_hw": list(self.size_hw),
            "cfa": self.cfa,
            "exposure_s": list(self.exposure_s),
            "paths": list(self.paths),
            "dtype": str(self.frames.dtype).replace("torch.", ""),
        }

    @classmethod
    def from_files(cls, paths: Sequence[str | os.PathLike], **kwargs: Any) -> Burst:
        """Load a burst from a list of files; see :func:`load_burst`."""
        if isinstance(paths, (str, os.PathLike)):
            paths = [paths]
        return load_burst(list(paths), **kwargs)

    @classmethod
    def from_folder(cls, folder: str | os.PathLike, **kwargs: Any) -> Burst:
        """Load every image or raw file of a folder; see :func:`load_burst`."""
        if not os.path.isdir(folder):
            raise BurstError(f"{os.fspath(folder)}: not a folder")
        return load_burst(folder, **kwargs)


def read_exposure_table(path: str | os.PathLike) -> dict[str, float]:
    """Read a plain-text table ``NAME EXPOSURE_SECONDS ...`` (``#`` comments), e.g. ``image_list.txt``.

    Returns:
        ``{file name: exposure in seconds}``, usable as ``load_burst(..., exposure_s=table)``.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "list.txt"
        >>> _ = p.write_text("# name exposure\\na.png 0.5 2\\nb.png 0.25 4\\n")
        >>> read_exposure_table(p)
        {'a.png': 0.5, 'b.png': 0.25}
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise MissingFileError(f"{p}: no such file")
    table: dict[str, float] = {}
    with open(p, encoding="utf-8", errors="replace") as f:
        for i, line in enumerate(f, 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            cols = line.split()
            try:
                t = float(cols[1])
            except (IndexError, ValueError):
                raise BurstError(f"{p}:{i}: expected 'NAME EXPOSURE_SECONDS', got {line[:60]!r}") from None
            if not t > 0:
                raise BurstError(f"{p}:{i}: exposure time must be positive, got {t}")
            table[cols[0]] = t
    return table


def _expand(
    source: str | os.PathLike | Sequence[str | os.PathLike], exts: tuple[str, ...]
) -> tuple[list[str], str]:
    if isinstance(source, (str, os.PathLike)):
        items, label = [source], os.fspath(source)
    else:
        items = list(source)
        label = "the list of frames"
        if not items:
            raise BurstError("empty list of frames: give at least one file or folder")
    files: list[str] = []
    for it in items:
        p = os.fspath(it)
        if os.path.isdir(p):
            found = [
                os.path.join(p, f)
                for f in os.listdir(p)
                if Path(f).suffix.lower() in exts
                and not f.startswith(".")
                and os.path.isfile(os.path.join(p, f))
            ]
            if not found:
                raise BurstError(f"{p}: no image or raw files in folder (extensions {', '.join(exts)})")
            files += found
        elif not os.path.exists(p):
            raise MissingFileError(f"{p}: no such file or folder")
        else:
            files.append(p)
    return files, label


def _exposures(
    exposure_s: Sequence[float | None] | Mapping[str, float] | None,
    paths: list[str],
    found: list[float | None],
) -> list[float | None]:
    if exposure_s is None:
        return found
    if isinstance(exposure_s, Mapping):
        out = []
        for p, t in zip(paths, found):
            name = os.path.basename(p)
            v = exposure_s.get(name, exposure_s.get(p, exposure_s.get(Path(name).stem)))
            out.append(float(v) if v is not None else t)
        return out
    vals = list(exposure_s)
    if len(vals) != len(paths):
        raise BurstError(f"exposure_s has {len(vals)} values for {len(paths)} frames (in sorted order)")
    out = []
    for p, v in zip(paths, vals):
        if v is not None and not float(v) > 0:
            raise BurstError(f"{p}: exposure time must be positive, got {v}")
        out.append(None if v is None else float(v))
    return out


def _mismatch(files: list[str], p: str, what: str, got: Any, want: Any) -> BurstError:
    return BurstError(
        f"{p}: {what} {got} differs from {want} of {files[0]}; all frames of a burst must match"
    )


def _check_same(files: list[str], p: str, h: dict[str, Any], h0: dict[str, Any]) -> None:
    """Frame ``p`` (header dict ``h``) must match the first frame (``h0``)."""
    (hh, ww), (h0h, w0w) = h["size_hw"], h0["size_hw"]
    if (hh, ww) != (h0h, w0w):
        raise _mismatch(files, p, "size", f"{ww}x{hh}", f"{w0w}x{h0h}")
    if h["channels"] != h0["channels"]:
        raise _mismatch(files, p, "channel count", h["channels"], h0["channels"])
    if h.get("cfa") != h0.get("cfa"):
        raise _mismatch(files, p, "CFA pattern", h.get("cfa"), h0.get("cfa"))
    if h.get("is_float") != h0.get("is_float"):
        kind = {True: "float (EXR/HDR)", False: "integer"}
        raise _mismatch(
            files, p, "sample type", kind[bool(h.get("is_float"))], kind[bool(h0.get("is_float"))]
        )


def _image_header(info: Any) -> dict[str, Any]:
    d = info.as_dict()
    d.update(kind="image", size_hw=[info.height, info.width], cfa=None)
    return d


def _raw_header(fr: Any) -> dict[str, Any]:
    d = fr.as_dict()
    d.update(kind="raw", channels=1, is_float=False, size_hw=list(fr.size_hw))
    return d


def _plan(
    paths_or_folder: Any, extensions: Sequence[str] | None, sort: bool, min_frames: int
) -> tuple[list[str], str, bool]:
    if int(min_frames) < 1:
        raise ValueError(f"min_frames must be >= 1, got {min_frames}")
    exts = (
        tuple(e.lower() if e.startswith(".") else "." + e.lower() for e in extensions)
        if extensions
        else IMAGE_EXTENSIONS + RAW_EXTENSIONS
    )
    files, label = _expand(paths_or_folder, exts)
    is_folder = isinstance(paths_or_folder, (str, os.PathLike)) and os.path.isdir(paths_or_folder)
    if sort or is_folder:
        files = sorted(files, key=natural_key)
    if len(files) < min_frames:
        s = "s" if len(files) != 1 else ""
        raise BurstError(f"{label}: burst has {len(files)} frame{s}; at least {min_frames} needed")
    raw_flags = [Path(f).suffix.lower() in RAW_EXTENSIONS for f in files]
    if any(raw_flags) and not all(raw_flags):
        r = files[raw_flags.index(True)]
        o = files[raw_flags.index(False)]
        raise BurstError(f"{o}: not a raw file, but {r} is; a burst cannot mix raw and non-raw frames")
    return files, label, all(raw_flags)


def describe_burst(
    paths_or_folder: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    exposure_s: Sequence[float | None] | Mapping[str, float] | None = None,
    min_frames: int = 1,
    sort: bool = True,
    raw_crop: str = "visible",
    extensions: Sequence[str] | None = None,
) -> dict[str, Any]:
    """What :func:`load_burst` would load, from the file headers only (no pixels decoded).

    Checks the same things (files exist and are readable, sizes, channels, CFA and sample
    types agree) and raises the same errors.

    Returns:
        ``{"n_frames", "size_hw", "channels", "cfa", "is_raw", "exposure_s", "paths", "frames"}``
        where ``frames`` holds one header dict per frame.

    Example:
        >>> import tempfile, pathlib
        >>> from srtorch.io import write_image
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> for i in range(2):
        ...     _ = write_image(d / f"f{i}.png", torch.zeros(3, 4, 5), bits=16)
        >>> info = describe_burst(d)
        >>> info["n_frames"], info["size_hw"], info["frames"][0]["bit_depth"]
        (2, [4, 5], 16)
    """
    from srtorch.io.image import read_image_info
    from srtorch.io.raw import read_raw_info

    files, _, is_raw = _plan(paths_or_folder, extensions, sort, min_frames)
    heads: list[dict[str, Any]] = []
    for p in files:
        h = _raw_header(read_raw_info(p, crop=raw_crop)) if is_raw else _image_header(read_image_info(p))
        if heads:
            _check_same(files, p, h, heads[0])
        heads.append(h)
    times = _exposures(exposure_s, files, [h.get("exposure_s") for h in heads])
    for h, t in zip(heads, times):
        h["exposure_s"] = t
    h0 = heads[0]
    return {
        "n_frames": len(files),
        "size_hw": list(h0["size_hw"]),
        "channels": h0["channels"],
        "cfa": h0.get("cfa"),
        "is_raw": is_raw,
        "exposure_s": times,
        "paths": files,
        "frames": heads,
    }


def load_burst(
    paths_or_folder: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    exposure_s: Sequence[float | None] | Mapping[str, float] | None = None,
    min_frames: int = 1,
    sort: bool = True,
    dtype: torch.dtype = torch.float32,
    raw_crop: str = "visible",
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
    max_bytes: int | None = DEFAULT_MAX_BYTES,
    extensions: Sequence[str] | None = None,
) -> Burst:
    """Load a burst from files and/or folders of images (PNG, TIFF, JPEG, EXR, HDR) or raw files.

    Args:
        paths_or_folder: a folder (all files with an image or raw extension in it), a file, or a
            list of files/folders.
        exposure_s: override the EXIF exposure times: a sequence with one value per frame, in the
            *sorted* order, or a mapping from file name (or stem, or path) to seconds (e.g. from
            :func:`read_exposure_table`); frames absent from a mapping keep their EXIF value.
        min_frames: fewer frames than this is an error (e.g. 2 for super-resolution).
        sort: sort frames by :func:`natural_key` of their paths (default); ``False`` keeps the
            given order (a folder's files are always sorted).
        dtype: floating dtype of the frames.
        raw_crop: crop of raw frames, see :func:`srtorch.io.read_raw`.
        max_pixels: per-frame limit on ``W * H`` (checked from the header, before decoding).
        max_bytes: limit on the whole burst's memory, checked before allocating.
        extensions: the extensions taken from folders (default: image and raw extensions).

    Returns:
        :class:`Burst`.

    Raises:
        BurstError: empty list/folder, too few frames, mixed sizes, channel counts, CFA patterns,
            or raw with non-raw frames, too large a burst, bad ``exposure_s``.
        MissingFileError: a file does not exist.
        ImageReadError: a file is unreadable, truncated, or not an image.

    Example:
        >>> import tempfile, pathlib
        >>> from srtorch.io import write_image
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> for i in (10, 2, 1):
        ...     _ = write_image(d / f"f{i}.png", torch.full((3, 4, 5), i / 10))
        >>> b = load_burst(d, exposure_s=[1.0, 0.5, 0.25])
        >>> [pathlib.Path(p).name for p in b.paths], b.frames.shape
        (['f1.png', 'f2.png', 'f10.png'], torch.Size([3, 3, 4, 5]))
    """
    from srtorch.io.image import read_image_info, read_image_with_info
    from srtorch.io.raw import read_raw

    if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise ValueError(f"dtype must be a floating torch dtype, got {dtype}")
    files, label, is_raw = _plan(paths_or_folder, extensions, sort, min_frames)
    itemsize = torch.empty((), dtype=dtype).element_size()

    def check_bytes(c: int, h: int, w: int) -> None:
        need = len(files) * c * h * w * itemsize
        if max_bytes is not None and need > max_bytes:
            raise BurstError(
                f"{label}: {len(files)} frames of {w}x{h}x{c} need {need / 2**30:.1f} GiB "
                f"(> max_bytes={max_bytes / 2**30:.1f} GiB); raise max_bytes to load them"
            )

    metadata: list[dict[str, Any]] = []
    cfa: str | None = None
    if is_raw:  # raw headers cost a decode: read each frame once, checking as we go
        frames_list = []
        for p in files:
            fr = read_raw(p, crop=raw_crop, dtype=dtype, max_pixels=max_pixels)
            h = _raw_header(fr)
            if metadata:
                _check_same(files, p, h, metadata[0])
            else:
                cfa = fr.cfa
                check_bytes(1, *fr.size_hw)
            frames_list.append(fr.mosaic)
            metadata.append(h)
        frames = torch.stack(frames_list)
    else:
        for p in files:  # headers first: fail before decoding anything
            h = _image_header(read_image_info(p))
            if metadata:
                _check_same(files, p, h, metadata[0])
            metadata.append(h)
        h0 = metadata[0]
        check_bytes(h0["channels"], *h0["size_hw"])
        frames = torch.empty((len(files), h0["channels"], *h0["size_hw"]), dtype=dtype)
        for k, p in enumerate(files):
            img, _ = read_image_with_info(p, dtype=dtype, max_pixels=max_pixels)
            if img.shape != frames.shape[1:]:
                raise _mismatch(files, p, "decoded shape", tuple(img.shape), tuple(frames.shape[1:]))
            frames[k] = img
    found_t = [m.get("exposure_s") for m in metadata]
    times = _exposures(exposure_s, files, found_t)
    for m, t in zip(metadata, times):
        m["exposure_s"] = t
    return Burst(frames=frames, exposure_s=times, cfa=cfa, metadata=metadata, paths=files)
