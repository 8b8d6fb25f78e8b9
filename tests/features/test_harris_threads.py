"""Concurrent ``harris_stack`` calls from several Python threads (CIFT's threaded strips).

The strip workers set their own torch thread count to 1. That also sets the process-wide
count a thread picks up on its first torch call, so the caller puts it back as soon as its
workers have started (under ``srtorch.features.harris._THREADS_LOCK``): two calls from
different Python threads must neither change each other's numbers nor leave any thread,
fresh ones included, with a count other than the caller's.
"""

from __future__ import annotations

import threading

import torch

from srtorch.features import harris, harris_stack


def _run_in_fresh_thread(fn):
    out: list = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


def test_two_threads_at_once_same_numbers_and_thread_count_restored(rng):
    xs = [torch.rand(1, 1, 160, 96, generator=rng, dtype=torch.float64) for _ in range(2)]
    c = torch.linspace(0, 1, 4, dtype=torch.float64)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        want = [harris_stack(x, c, 50.0, tile=8) for x in xs]  # sequential
        got: dict[tuple[int, int], torch.Tensor] = {}
        counts: dict[int, list[int]] = {0: [], 1: []}
        fresh: list[int] = []
        errors: list[BaseException] = []
        start = threading.Barrier(2)

        def job(i: int) -> None:  # a fresh thread: its first torch call reads the process default
            try:
                start.wait()
                for rep in range(6):
                    got[i, rep] = harris_stack(xs[i], c, 50.0, tile=8)
                    counts[i].append(torch.get_num_threads())
                    with harris._THREADS_LOCK:  # outside any call's start-up: the default is 2
                        fresh.append(_run_in_fresh_thread(torch.get_num_threads))
            except BaseException as e:  # pragma: no cover - reported below
                errors.append(e)

        threads = [threading.Thread(target=job, args=(i,)) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert len(got) == 12
        for (i, _), y in got.items():
            torch.testing.assert_close(y, want[i], rtol=0, atol=0)
        assert counts == {0: [2] * 6, 1: [2] * 6}
        assert fresh == [2] * 12
        assert torch.get_num_threads() == 2  # the calling thread's count, after both
        assert _run_in_fresh_thread(torch.get_num_threads) == 2
    finally:
        torch.set_num_threads(before)


def test_fresh_caller_thread_started_inside_another_calls_start_up():
    """A caller thread whose first torch call is ``harris_stack`` reads the count under the lock.

    Emulates another call's start-up window (lock held, process default 1): the fresh thread
    must not initialise its count from that 1 (it waits for the lock before any torch op).
    """
    x = torch.rand(1, 1, 64, 48, generator=torch.Generator().manual_seed(0))
    c = torch.linspace(0, 1, 3)
    want = harris_stack(x, c, 50.0, tile=8)
    before = torch.get_num_threads()
    got: list = []
    try:
        torch.set_num_threads(2)

        def job() -> None:
            got.append(harris_stack(x, c, 50.0, tile=8))
            got.append(torch.get_num_threads())

        with harris._THREADS_LOCK:
            torch.set_num_threads(1)  # what a call's workers leave as the default for a moment
            t = threading.Thread(target=job)
            t.start()
            t.join(0.2)  # the thread gets as far as it can (the lock)
            torch.set_num_threads(2)
        t.join()
        assert len(got) == 2 and got[1] == 2
        torch.testing.assert_close(got[0], want, rtol=0, atol=0)
    finally:
        torch.set_num_threads(before)


def test_a_worker_that_cannot_start_raises_instead_of_hanging(monkeypatch):
    """If starting a strip thread fails, the call raises (the started workers are released)."""

    class Failing(harris.ThreadPoolExecutor):
        n = 0

        def submit(self, *a, **k):
            Failing.n += 1
            if Failing.n == 2:
                raise RuntimeError("can't start new thread")
            return super().submit(*a, **k)

    monkeypatch.setattr(harris, "ThreadPoolExecutor", Failing)
    x = torch.rand(1, 1, 64, 48, generator=torch.Generator().manual_seed(0))
    before = torch.get_num_threads()
    errors: list = []

    def call() -> None:
        try:
            harris_stack(x, torch.linspace(0, 1, 3), 50.0, tile=8)
        except RuntimeError as e:
            errors.append(e)

    try:
        torch.set_num_threads(2)
        t = threading.Thread(target=call, daemon=True)
        t.start()
        t.join(60)
        assert not t.is_alive(), "harris_stack hung"
        assert len(errors) == 1 and "start new thread" in str(errors[0])
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
