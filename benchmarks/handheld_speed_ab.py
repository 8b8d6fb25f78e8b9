"""A/B of the hand-held path's speed (issue 15, session 8): main's code against this branch, same process.

One process, alternating repeats of the 8 x 1 MP x2 case of :mod:`benchmarks.handheld_speed`
(its frames, its three stages), per stage CPU (``time.process_time``) and wall time:

  * ``A`` (before): ``register_burst(workers=1)`` (the pairs one after the other), ``align_local``
    from ``--old-local`` and ``merge_Wronski2019`` from ``--old-merge`` (main's
    ``srtorch/registration/local.py`` and ``srtorch/solvers/wronski2019.py``, written out by
    ``git show main:...``; this branch's when not given) with ``tile_pixels=1 << 21`` and main's
    ``noise_sigma_Immerkaer1996`` (``F.conv2d``);
  * ``B``: this branch with ``workers=1`` in ``align_local`` and the merge (their operations on all
    threads, frames / bands in turn; only the registration's pairs concurrent);
  * ``C`` (after): this branch's defaults (``workers=None``: frames / bands concurrently too, one
    thread each).

The process is warm after the first repeat: one-off set-up costs (oneDNN's per-shape
convolution set-up in the merge's noise estimate, ~0.6 CPU s) show only in the first ``A``;
``benchmarks/handheld_speed.py`` (a fresh process per case) includes them.

Run:  python -m benchmarks.handheld_speed_ab --threads 1 --repeats 3 --old-local /tmp/old_local.py \
          --old-merge /tmp/old_wronski.py
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import math
import os
import sys
import time

import torch
import torch.nn.functional as F

from benchmarks.common import run_metadata, save_json
from benchmarks.handheld_speed import make_frames


def _old_noise_sigma(y: torch.Tensor) -> torch.Tensor:
    """main's ``noise_sigma_Immerkaer1996`` (one ``F.conv2d``)."""
    h, w = y.shape[-2:]
    M = torch.tensor([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]], dtype=y.dtype, device=y.device)
    z = F.conv2d(y.reshape(-1, 1, h, w), M.view(1, 1, 3, 3)).abs().flatten(1).sum(1)
    return (math.sqrt(math.pi / 2) / (6 * (h - 2) * (w - 2)) * z).view(y.shape[:-2])


@contextlib.contextmanager
def _old_noise():
    import srtorch.solvers.pocs as pocs  # the merge's noise estimate comes through srtorch.solvers.pocs

    new = pocs.noise_sigma_Immerkaer1996
    pocs.noise_sigma_Immerkaer1996 = _old_noise_sigma
    try:
        yield
    finally:
        pocs.noise_sigma_Immerkaer1996 = new


def _load(path: str, name: str, attr: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return getattr(mod, attr)


def run(variant: str, frames: torch.Tensor, old_align, old_merge) -> dict:
    from srtorch.registration import align_local, register_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    a = variant == "A"
    merge = old_merge if a and old_merge is not None else merge_Wronski2019
    kw = {"workers": 1} if variant == "B" else {}
    t0, c0 = time.perf_counter(), time.process_time()
    reg = register_burst(
        frames, reference=0, generator=torch.Generator().manual_seed(0), workers=1 if a else None
    )
    H = reg.H_ref_src.float()
    t1, c1 = time.perf_counter(), time.process_time()
    al = (old_align if a and old_align is not None else align_local)(frames, 0, H_ref_src=H, **kw)
    flow = al.flow_src_ref
    del al
    t2, c2 = time.perf_counter(), time.process_time()
    with _old_noise() if a else contextlib.nullcontext():
        out = merge(frames, 2, flow=flow, tile_pixels=(1 << 21) if a else None, **kw)
    t3, c3 = time.perf_counter(), time.process_time()
    return {"variant": variant, "H": H, "flow": flow, "image": out.image,
            "cpu_registration": c1 - c0, "cpu_align": c2 - c1, "cpu_merge": c3 - c2, "cpu_total": c3 - c0,
            "wall_registration": t1 - t0, "wall_align": t2 - t1, "wall_merge": t3 - t2, "wall_total": t3 - t0,
            "load_avg": os.getloadavg()}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mp", type=float, default=1.0)
    ap.add_argument("--old-local", default="", help="main's srtorch/registration/local.py (git show)")
    ap.add_argument("--old-merge", default="", help="main's srtorch/solvers/wronski2019.py (git show)")
    ap.add_argument("--variants", nargs="*", default=["A", "C"], help="of A (main), B, C (branch)")
    ap.add_argument("--name", default="")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    frames, H_true = make_frames(8, a.mp)
    old_align = _load(a.old_local, "old_local", "align_local") if a.old_local else None
    old_merge = _load(a.old_merge, "old_wronski", "merge_Wronski2019") if a.old_merge else None
    rows, first_a = [], {}
    for rep in range(a.repeats):
        for v in a.variants if rep % 2 == 0 else a.variants[::-1]:  # rep 0 runs the first variant first
            r = run(v, frames, old_align, old_merge)
            H = r.pop("H")
            r["registration_max_err_px"] = float((H[:, :2, 2] - H_true[:, :2, 2]).abs().max())
            for k in ("flow", "image"):
                x = r.pop(k)
                first_a.setdefault(k, x)
                r[f"{k}_max_diff_vs_first_A"] = float((x - first_a[k]).abs().max())
            r["repeat"] = rep
            rows.append(r)
            print({k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}, flush=True)
    summary = {}
    for v in a.variants:
        rs = [r for r in rows if r["variant"] == v]
        summary[v] = {k: [round(r[k], 3) for r in rs] for k in rs[0] if k.startswith(("cpu_", "wall_"))}
    out = {"rows": rows, "summary": summary, "args": vars(a), "meta": run_metadata(),
           "old_align_local": bool(old_align), "old_merge": bool(old_merge),
           "load_avg_end": os.getloadavg()}  # fmt: skip
    if a.name:
        save_json(a.name, out)
    print(summary)


if __name__ == "__main__":
    main()
