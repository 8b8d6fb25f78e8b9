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
