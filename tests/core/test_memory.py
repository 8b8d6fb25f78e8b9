"""``srtorch.core.memory``: freed memory kept for reuse while a pipeline runs (glibc)."""

from __future__ import annotations

import resource
import threading

import pytest
import torch

import srtorch.core.memory as mem
from srtorch.core.memory import HEAP_REUSE_ENV, heap_reuse_available, reuse_freed_memory

glibc = pytest.mark.skipif(mem._glibc() is None, reason="the C library is not glibc")


def _thp_always() -> bool:
    try:
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            return "[always]" in f.read()
    except OSError:
        return False


@pytest.fixture
def clean_env(monkeypatch):
    for k in (HEAP_REUSE_ENV, "GLIBC_TUNABLES", *mem._USER_MALLOC_ENV):
        monkeypatch.delenv(k, raising=False)
    return monkeypatch


def _faults_of_second_fill(nbytes: int) -> int:
    """Minor page faults of filling a fresh ``nbytes / 2`` tensor after one of ``nbytes`` was freed.

    The second block is smaller so that it fits in the freed one whatever lies around it: a block of
    exactly the freed size may not (``posix_memalign`` asks for the alignment on top, and a small
    allocation made in between keeps the freed block from merging with the top of the heap).
    """
    a = torch.empty(nbytes // 4)
    a.fill_(1.0)
    del a
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    b = torch.empty(nbytes // 8)
    b.fill_(2.0)
    f = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    del b
    return f


@glibc
@pytest.mark.skipif(_thp_always(), reason="transparent huge pages: a fault per 2 MiB, not per page")
def test_freed_memory_is_reused_inside_the_block(clean_env):
    n = 64 * 2**20  # above glibc's largest mmap threshold (32 MiB): a fresh mmap every time by default
    outside = _faults_of_second_fill(n)
    with reuse_freed_memory() as on:
        assert on is True
        inside = _faults_of_second_fill(n)
    assert outside > n // 2 // 4096 // 2  # a fault per page (or most of them): 32 MiB is mmap'ed
    assert inside < outside // 4
    assert mem._depth == 0


def test_disabled_by_the_environment_or_a_user_malloc_setting(clean_env):
    clean_env.setenv(HEAP_REUSE_ENV, "0")
    assert heap_reuse_available() is False
    with reuse_freed_memory() as on:
        assert on is False
    clean_env.delenv(HEAP_REUSE_ENV)
    clean_env.setenv("GLIBC_TUNABLES", "glibc.malloc.trim_threshold=0")
    assert heap_reuse_available() is False
    clean_env.setenv("GLIBC_TUNABLES", "glibc.rtld.nns=2")  # not a malloc setting
    assert heap_reuse_available() is (mem._glibc() is not None)
    clean_env.delenv("GLIBC_TUNABLES")
    clean_env.setenv("MALLOC_ARENA_MAX", "2")
    assert heap_reuse_available() is False


@glibc
def test_nested_and_threaded_blocks_restore_once(clean_env, monkeypatch):
    calls = []
    lib = mem._glibc()

    class Spy:
        def mallopt(self, p, v):
            calls.append(("mallopt", p, v))
            return lib.mallopt(p, v)

        def malloc_trim(self, pad):
            calls.append(("trim", pad))
            return lib.malloc_trim(pad)

    monkeypatch.setattr(mem, "_glibc", lambda: Spy())
    with reuse_freed_memory():
        with reuse_freed_memory():
            assert mem._depth == 2
        assert mem._depth == 1
        assert [c[0] for c in calls] == ["mallopt", "mallopt"]
    assert mem._depth == 0
    assert calls == [
        ("mallopt", mem._M_MMAP_MAX, 0),
        ("mallopt", mem._M_TRIM_THRESHOLD, mem._KEEP_TRIM_THRESHOLD),
        ("mallopt", mem._M_MMAP_MAX, mem._DEFAULT_MMAP_MAX),
        ("mallopt", mem._M_TRIM_THRESHOLD, mem._DEFAULT_TRIM_THRESHOLD),
        ("trim", 0),
    ]
    # two threads in overlapping blocks: set by the first, restored by the last
    calls.clear()
    inside, leave = threading.Barrier(3), threading.Event()

    def job():
        with reuse_freed_memory():
            inside.wait()
            leave.wait()

    ts = [threading.Thread(target=job) for _ in range(2)]
    for t in ts:
        t.start()
    inside.wait()
    assert mem._depth == 2 and len(calls) == 2
    leave.set()
    for t in ts:
        t.join()
    assert mem._depth == 0 and len(calls) == 5 and calls[-1] == ("trim", 0)
    # an error inside the block restores too
    calls.clear()
    with pytest.raises(RuntimeError, match="inside"), reuse_freed_memory():
        raise RuntimeError("inside")
    assert mem._depth == 0 and calls[-1] == ("trim", 0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pipeline_output_identical_with_and_without(clean_env, dtype):
    from srtorch.pipelines.burst_sr import enhance_burst
    from srtorch.pipelines.synthetic import textured_scene
    from srtorch.synth import synthesize_burst

    g = torch.Generator().manual_seed(3)
    sb = synthesize_burst(textured_scene(g, 3, 96), 4, 2, psf=0.6, noise_sigma=0.005, generator=g)
    frames = sb.frames[0].to(dtype)
    out = {}
    for env in ("0", "1"):
        clean_env.setenv(HEAP_REUSE_ENV, env)
        res = enhance_burst(frames, 2, generator=torch.Generator().manual_seed(0))
        out[env] = res.image
    assert out["1"].dtype == dtype and out["1"].device == frames.device
    assert torch.equal(out["0"], out["1"])
    assert mem._depth == 0


@glibc
def test_release_trims_only_inside_a_block(clean_env, monkeypatch):
    calls = []
    lib = mem._glibc()

    class Spy:
        def mallopt(self, p, v):
            return lib.mallopt(p, v)

        def malloc_trim(self, pad):
            calls.append(pad)
            return lib.malloc_trim(pad)

    monkeypatch.setattr(mem, "_glibc", lambda: Spy())
    assert mem.release_freed_memory() is False and calls == []
    with reuse_freed_memory():
        assert mem.release_freed_memory() is True
        assert calls == [0]
    assert calls == [0, 0]  # and the block's own exit


@glibc
def test_tiled_solve_trims_between_tiles(clean_env, monkeypatch):
    from srtorch.solvers import super_resolve_tiled

    trims = []
    monkeypatch.setattr(mem, "release_freed_memory", lambda: trims.append(1) or True)
    burst = torch.full((1, 2, 1, 20, 20), 0.5)
    res = super_resolve_tiled(burst, torch.eye(3).repeat(2, 1, 1), 2, tile=8, halo=4, method="cg", max_iter=1)
    assert res.info["tiles"] == len(trims) == 9
