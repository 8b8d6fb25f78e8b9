"""Freed CPU memory kept for reuse while a pipeline runs (glibc's allocator).

torch allocates every CPU tensor with ``malloc`` and has no caching allocator on the CPU.
glibc serves a block above its mmap threshold (at most 32 MiB) by a fresh ``mmap`` and
returns it to the system on ``free``. The pipelines' working tensors are larger (a frame
stack of 8 x 3 x 1 MP in float32 is 96 MB, an HR image of 3 x 4 MP 48 MB), so every
temporary gets new pages and every first write to each page is a page fault (the kernel
zeroes it). In the virtual machines these benchmarks run on that costs ~3 µs per 4 KiB
page: a fresh 96 MB temporary costs ~70 ms of CPU before the arithmetic starts, five
times an elementwise pass over it (``benchmarks/results/pipeline.md``, session 9). The
robust SR stage of the 8 x 1 MP x2 pipeline made 7.4 million page faults, more than half
its CPU time.

:func:`reuse_freed_memory` sets glibc to serve every block from its heap
(``M_MMAP_MAX = 0``) and to keep freed memory there (``M_TRIM_THRESHOLD`` 2 GiB) while the
block runs; the outermost exit puts glibc's defaults back and returns the free memory to the
system (``malloc_trim(0)``). Values are unchanged: only where the bytes live changes, so
every result is bit-for-bit the one without it. The price is the heap's fragmentation: the
process's peak resident memory is the heap's high-water mark, a few hundred MB above the
live peak (3.64 instead of 2.93 GiB on that pipeline).

It does nothing (and yields ``False``) where the C library is not glibc, when
``SRTORCH_HEAP_REUSE=0`` is set, and when the process set glibc's malloc parameters itself
(``GLIBC_TUNABLES`` with ``glibc.malloc.``, or the ``MALLOC_*_`` variables): those choices
are the user's.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

__all__ = [
    "HEAP_REUSE_ENV",
    "heap_reuse_available",
    "release_freed_memory",
    "reuse_freed_memory",
    "with_freed_memory_reuse",
]

#: the environment variable that turns :func:`reuse_freed_memory` off (``0``, ``false``, ``no``, ``off``)
HEAP_REUSE_ENV = "SRTORCH_HEAP_REUSE"

# mallopt parameters (malloc.h) and glibc's defaults
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_DEFAULT_TRIM_THRESHOLD, _DEFAULT_MMAP_MAX = 128 * 1024, 65536
_KEEP_TRIM_THRESHOLD = 2**31 - 1  # mallopt takes an int
_USER_MALLOC_ENV = ("MALLOC_MMAP_MAX_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TOP_PAD_",
                    "MALLOC_ARENA_MAX")  # fmt: skip

_lock = threading.Lock()
_depth = 0
_libc: Any = None
_libc_checked = False

F = TypeVar("F", bound=Callable[..., Any])


def _glibc() -> Any:
    """The process's glibc (``mallopt``, ``malloc_trim``), or ``None``."""
    global _libc, _libc_checked
    if not _libc_checked:
        _libc_checked = True
        if sys.platform.startswith("linux"):
            try:
                lib = ctypes.CDLL(None)
                if all(hasattr(lib, f) for f in ("gnu_get_libc_version", "mallopt", "malloc_trim")):
                    lib.mallopt.argtypes, lib.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
                    lib.malloc_trim.argtypes, lib.malloc_trim.restype = [ctypes.c_size_t], ctypes.c_int
                    _libc = lib
            except OSError:  # pragma: no cover - no C library to load
                _libc = None
    return _libc


def _user_configured() -> bool:
    """Whether the environment sets glibc's malloc parameters (the user's choice wins)."""
    if "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return True
    return any(k in os.environ for k in _USER_MALLOC_ENV)


def _disabled() -> bool:
    return os.environ.get(HEAP_REUSE_ENV, "1").strip().lower() in ("0", "false", "no", "off")


def heap_reuse_available() -> bool:
    """Whether :func:`reuse_freed_memory` would change anything here (glibc, not disabled, not user-set).

    Example:
        >>> isinstance(heap_reuse_available(), bool)
        True
    """
    return _glibc() is not None and not _disabled() and not _user_configured()


@contextlib.contextmanager
def reuse_freed_memory() -> Iterator[bool]:
    """Inside the block glibc keeps freed memory for the next allocations (see the module docstring).

    Re-entrant and thread-safe: the settings are made by the outermost block and undone when the
    last open block exits. Yields whether they are in effect.

    Example:
        >>> import torch
        >>> with reuse_freed_memory():
        ...     y = torch.ones(1000, 1000) + 1
        >>> float(y[0, 0])
        2.0
    """
    global _depth
    lib = _glibc() if heap_reuse_available() else None
    if lib is None:
        yield False
        return
    with _lock:
        if _depth == 0:
            lib.mallopt(_M_MMAP_MAX, 0)
            lib.mallopt(_M_TRIM_THRESHOLD, _KEEP_TRIM_THRESHOLD)
        _depth += 1
    try:
        yield True
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                lib.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
                lib.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
                lib.malloc_trim(0)


def release_freed_memory() -> bool:
    """Inside :func:`reuse_freed_memory`: give the heap's free memory back to the system now.

    The heap keeps every freed block, and a block of the same size does not always fit back into
    the hole an earlier one left (``posix_memalign`` asks for the alignment on top, and small
    allocations land in between), so over a long run of independent steps the heap's high-water
    mark keeps growing: a tiled 12 MP x 8 solve ran out of 24 GiB. Loops whose iterations share no
    large tensors (the tiles of :func:`srtorch.solvers.tiling.run_tiled`) call this between
    iterations (``malloc_trim(0)``): fragmentation then stays that of one iteration, and each
    iteration pays the page faults of its first allocations only. Outside a block (or without
    glibc) it does nothing. Returns whether it trimmed.

    Example:
        >>> release_freed_memory()
        False
    """
    lib = _glibc()
    if lib is None or _depth == 0:
        return False
    lib.malloc_trim(0)
    return True


def with_freed_memory_reuse(fn: F) -> F:
    """Decorator: ``fn`` runs inside :func:`reuse_freed_memory` (the pipelines' front doors)."""

    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        with reuse_freed_memory():
            return fn(*args, **kwargs)

    return wrapped  # type: ignore[return-value]
