"""Running independent pieces of one stage concurrently on the CPU, one thread per operation.

Several stages split their work into independent pieces (frame pairs in
:func:`srtorch.registration.register_burst`, frames in :func:`srtorch.registration.align_local`,
output bands in :func:`srtorch.solvers.wronski2019.merge_Wronski2019`) and run the pieces on a pool
of threads while torch runs each operation on one thread. The pieces are made of many small
operations, and a per-operation thread barrier costs more than it gains there. Every operation
then runs single-threaded, so the result is the ``workers=1`` result under
``torch.set_num_threads(1)``, bit for bit, whatever the thread count.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import torch

__all__ = ["map_pieces", "one_thread_per_operation", "resolve_workers"]


def resolve_workers(workers: int | None, device: torch.device) -> int:
    """The number of pieces run at once: ``None`` is ``torch.get_num_threads()`` on the CPU, else 1.

    Raises:
        ValueError: ``workers`` is not an integer ``>= 1`` or ``None``.

    Example:
        >>> resolve_workers(3, torch.device("cpu")), resolve_workers(None, torch.device("meta"))
        (3, 1)
    """
    if workers is None:
        workers = torch.get_num_threads() if device.type == "cpu" else 1
    if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1 or None, got {workers!r}")
    return workers


@contextlib.contextmanager
def one_thread_per_operation() -> Iterator[None]:
    """torch at one intra-op thread inside the block; the thread count before it restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def map_pieces(fn: Callable[[Any], Any], pieces: Iterable[Any], workers: int) -> Iterable[Any]:
    """``fn`` over ``pieces``, in order: one after the other (lazily) with ``workers <= 1``, else
    ``workers`` at a time on a thread pool with :func:`one_thread_per_operation` (a list).

    Example:
        >>> list(map_pieces(lambda x: x * x, range(4), 2))
        [0, 1, 4, 9]
    """
    if workers <= 1:
        return map(fn, pieces)
    from concurrent.futures import ThreadPoolExecutor

    with one_thread_per_operation(), ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, pieces))
