"""Errors raised by :mod:`srtorch.io`: one line, naming the file and the problem."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile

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


@contextlib.contextmanager
def captured_stderr():
    """Collect what C libraries (LibRaw, libpng...) print on the process's stderr (fd 2) while
    the block runs, instead of letting it reach the terminal; ``box["text"]`` holds it after.

    Example:
        >>> with captured_stderr() as box:
        ...     pass
        >>> box["text"]
        ''
    """
    box = {"text": ""}
    fd = 2  # C libraries write to fd 2 whatever sys.stderr is
    try:
        saved = os.dup(fd)
    except OSError:
        yield box
        return
    with tempfile.TemporaryFile() as tmp:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os.dup2(tmp.fileno(), fd)
        try:
            yield box
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", "replace").strip()
            box["text"] = one_line(text, 120) if text else ""
