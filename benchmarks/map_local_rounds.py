"""``path="map_local"`` with 0 and 2 robust rounds (``MAP_LOCAL_OPTIONS["robust_rounds"]``), session 7.

The bursts of ``benchmarks/handheld.py`` (same generator, same seed order: ``--moving`` or ``--parallax``,
CBSD68 photos 1-8, x2, 8 frames, estimated homographies); ground-truth PSNR whole image and per region
(border 4F), one process, 1 thread.

Run:  python -m benchmarks.map_local_rounds moving
      python -m benchmarks.map_local_rounds parallax
"""

from __future__ import annotations

import json
import os
import sys

import cv2
import numpy as np
import torch

from benchmarks.common import data_root, save_json
from benchmarks.handheld import make_burst, make_parallax_burst, psnr


def main(kind: str, limit: int = 8) -> None:
    from srtorch.pipelines import choose as ch
    from srtorch.pipelines import enhance_burst
    from srtorch.registration import register_burst

    torch.set_num_threads(1)
    exts = (".png", ".jpg", ".tif")
    files = sorted(p for p in (data_root() / "cbsd68").iterdir() if p.suffix.lower() in exts)
    rng = np.random.default_rng(0)
    rows = []
    saved = ch.MAP_LOCAL_OPTIONS["robust_rounds"]
    for p in files[:limit]:
        img = cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
        if kind == "parallax":
            img2 = cv2.cvtColor(cv2.imread(str(files[(files.index(p) + 17) % len(files)])), cv2.COLOR_BGR2RGB)
            gt, frames, _, obj = make_parallax_burst(img, img2, 2, 8, rng)
            masks = {"all": None, "far": 1 - obj, "near": obj}
        else:
            gt, frames, _, obj = make_burst(img, 2, 8, rng, moving=True)
            masks = {"all": None, "object": obj}
        ft = torch.tensor(np.stack(frames), dtype=torch.float32).permute(0, 3, 1, 2).contiguous()
        H = register_burst(ft, reference=0, generator=torch.Generator().manual_seed(0)).H_ref_src.float()
        row: dict = {"image": p.stem}
        for rr in (0, 2):
            ch.MAP_LOCAL_OPTIONS["robust_rounds"] = rr
            out = enhance_burst(ft, 2, homographies=H, path="map_local").image.permute(1, 2, 0).numpy()
            for k, m in masks.items():
                row[f"map_local_rr{rr}_{k}"] = psnr(out, gt, 8, m)
        ch.MAP_LOCAL_OPTIONS["robust_rounds"] = saved
        rows.append(row)
        print(json.dumps(row), flush=True)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "image"}
    print("MEAN", json.dumps(mean))
    note = f"path='map_local', MAP_LOCAL_OPTIONS robust_rounds 0 and 2, the bursts of handheld.py --{kind}"
    save_json(f"handheld_s7_cbsd68_{kind}_map_local_rounds",
              {"rows": rows, "mean": mean, "load_avg": os.getloadavg(), "note": note})  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "moving")
