"""``srtorch.core.threads``: the workers rule and the one-thread-per-operation pool."""

from __future__ import annotations

import pytest
import torch

from srtorch.core.threads import map_pieces, one_thread_per_operation, resolve_workers


def test_resolve_workers():
    assert resolve_workers(None, torch.device("cpu")) == torch.get_num_threads()
    assert resolve_workers(None, torch.device("meta")) == 1
    assert resolve_workers(4, torch.device("meta")) == 4
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="workers must be an integer >= 1 or None"):
            resolve_workers(bad, torch.device("cpu"))


def test_map_pieces_in_order_and_threads_restored():
    before = torch.get_num_threads()
    seen = []

    def fn(i):
        seen.append(torch.get_num_threads())
        return torch.arange(4.0).mul(i).sum().item()

    assert list(map_pieces(fn, range(6), 1)) == [6.0 * i for i in range(6)]
    assert list(map_pieces(fn, range(6), 3)) == [6.0 * i for i in range(6)]
    assert torch.get_num_threads() == before
    with one_thread_per_operation():
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_threads_restored_after_an_error():
    before = torch.get_num_threads()

    def fn(i):
        raise RuntimeError("piece failed")

    with pytest.raises(RuntimeError, match="piece failed"):
        map_pieces(fn, range(3), 2)
    assert torch.get_num_threads() == before
