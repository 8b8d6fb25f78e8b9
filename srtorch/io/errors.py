"""Errors raised by :mod:`srtorch.io`: one line, naming the file and the problem."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading

from srtorch.core.checks import SrtorchError

__all__ = [
    "ImageReadError",
    "ImageWriteError",
    "MissingFileError",
    "captured_stderr",
    "check_readable",
    "one_line",
]


class ImageReadError(SrtorchError, ValueError):
    """A file could not be read as an image or raw frame (unreadable, truncated, not an image, too big)."""


class MissingFileError(ImageReadError, FileNotFoundError):
    """The file does not exist (also a ``FileNotFoundError``)."""


class ImageWriteError(SrtorchError, ValueError):
    """An image could not be written (bad path, unsupported format or bit depth, would overwrite an input)."""


def one_line(msg: object, limit: int = 300) -> str:
    """Collapse a (library) error message onto one line of at most ``limit`` characters.

    Example:
        >>> one_line("bad\\n  scanline\\n")
        'bad; scanline'
    """
    parts = [p.strip() for p in str(msg).splitlines() if p.strip()]
    text = "; ".join(parts) or "unknown error"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_readable(path: str | os.PathLike) -> str:
    """Return ``path`` as a string; raise :class:`MissingFileError` / :class:`ImageReadError` early."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise MissingFileError(f"{p}: no such file")
    if os.path.isdir(p):
        raise ImageReadError(f"{p}: is a folder, not an image file")
    if os.path.getsize(p) == 0:
        raise ImageReadError(f"{p}: empty file (0 bytes)")
    return p


_CAPTURE_LOCK = threading.Lock()
_CAPTURE: dict = {"depth": 0, "saved": -1, "tmp": None}


@contextlib.contextmanager
def captured_stderr():
    """Collect what C libraries (LibRaw, libpng...) print on the process's stderr (fd 2) while
    the block runs, instead of letting it reach the terminal; ``box["text"]`` holds it after.

    Re-entrant and thread-safe: concurrent or nested blocks share one redirection, which is
    undone when the last one exits (anything written to fd 2 meanwhile is collected too).

    Example:
        >>> with captured_stderr() as box:
        ...     pass
        >>> box["text"]
        ''
    """
    box = {"text": ""}
    fd = 2  # C libraries write to fd 2 whatever sys.stderr is
    with _CAPTURE_LOCK:
        if _CAPTURE["depth"] == 0:
            try:
                saved = os.dup(fd)
            except OSError:
                saved = -1
            if saved >= 0:
                tmp = tempfile.TemporaryFile()
                with contextlib.suppress(Exception):
                    sys.stderr.flush()
                os.dup2(tmp.fileno(), fd)
                _CAPTURE.update(saved=saved, tmp=tmp)
        _CAPTURE["depth"] += 1
        tmp = _CAPTURE["tmp"]
        start = os.lseek(tmp.fileno(), 0, os.SEEK_CUR) if tmp is not None else 0
    try:
        yield box
    finally:
        with _CAPTURE_LOCK:
            _CAPTURE["depth"] -= 1
            text = ""
            if tmp is not None:
                end = os.lseek(tmp.fileno(), 0, os.SEEK_CUR)
                text = os.pread(tmp.fileno(), max(end - start, 0), start).decode("utf-8", "replace").strip()
            if _CAPTURE["depth"] == 0 and _CAPTURE["tmp"] is not None:
                os.dup2(_CAPTURE["saved"], fd)
                os.close(_CAPTURE["saved"])
                _CAPTURE["tmp"].close()
                _CAPTURE.update(saved=-1, tmp=None)
            box["text"] = one_line(text, 120) if text else ""
