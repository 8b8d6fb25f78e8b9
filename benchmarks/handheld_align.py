"""Local alignment (issue 15 item 1): flow end-point error on bursts with local motion, and cost.

Bursts are made here with numpy / OpenCV only (no srtorch operator): a CBSD68 photo
(``../shared/data/cbsd68``, not Kodak) is the scene at ``F x`` the LR resolution; every
frame is rendered on the standard pixel grid (HR sample ``X`` at LR ``(X - (F-1)/2) / F``),
each layer sampled through its own affine map (``cv2.remap``, cubic), Gaussian optics
(sigma 0.5 LR px), area integration (``cv2.resize(INTER_AREA)``), noise 0.01, 8 bits.

- ``object``: the background moves by a small random affine map (hand shake: +-3 px,
  +-0.5 deg, +-0.5 % scale); a disc textured from a second photo (radius 18 % of the short
  side) moves by its own translation (up to +-6 px more) on top.
- ``parallax``: two depth layers: the far one (top) moves by the hand-shake map, the near
  one (below a tilted line, texture of a second photo) by the same map plus an extra
  translation of 2-5 px (a camera translation seen at two depths).

Ground truth ``flow_src_ref`` on the reference grid (the layer seen at each reference
pixel, moved by its map). End-point error (EPE, LR px) over the reference pixels that stay
visible in the frame (not covered by the moving layer, inside the frame with a 4 px margin),
and inside the moving region (the disc / the near layer as seen in the reference), for:
zero motion, the global homography alone (``register_burst``), ``align_local`` on top of it
(smooth field; and with ``snap=0.25``, the motion-boundary refinement), ``align_local``
without it, OpenCV DIS (preset medium) and Farneback (OpenCV's sample parameters: 0.5, 3,
15, 3, 5, 1.2), in one process, 1 thread, with the process CPU time of each.

Speed: ``--speed`` times ``align_local`` (with a homography) on N frames of P megapixels
(mirror-tiled photo, sub-pixel translations), in a fresh subprocess per size so that the
peak RSS growth is that run's.

Run: ``python -m benchmarks.handheld_align [--photos 8] [--frames 8] [--scale 2]``
and ``python -m benchmarks.handheld_align --speed``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json

RESULTS = Path(__file__).parent / "results"


# ----------------------------------------------------------------------------- generator


def _affine(rng: np.random.Generator, shift: float, rot_deg: float, scale: float, centre) -> np.ndarray:
    """A random 2x3 affine map (ref -> src) about ``centre``."""
    a = np.deg2rad(rng.uniform(-rot_deg, rot_deg))
    s = 1 + rng.uniform(-scale, scale)
    R = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    c = np.asarray(centre, float)
    t = c - R @ c + rng.uniform(-shift, shift, 2)
    return np.hstack([R, t[:, None]])


def _inv(A: np.ndarray) -> np.ndarray:
    return cv2.invertAffineTransform(A)


def _apply(A: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return A[0, 0] * x + A[0, 1] * y + A[0, 2], A[1, 0] * x + A[1, 1] * y + A[1, 2]


def make_burst(
    photo: np.ndarray,
    photo2: np.ndarray,
    kind: str,
    n: int,
    F: int,
    rng: np.random.Generator,
    psf: float = 0.5,
    noise: float = 0.01,
    hr: bool = False,
):
    """Frames ``(n, h, w, 3)`` uint8, GT ``flow_src_ref`` ``(n, 2, h, w)``, visibility ``(n, h, w)``,
    moving-region mask ``(h, w)`` of the reference (frame 0), the background affine maps.

    With ``hr`` also the HR ground truth (the reference's scene before the optics, ``(F h, F w, 3)``
    float on [0, 1]) and the moving layer's mask on the HR grid ``(F h, F w)`` (bool): the
    super-resolution benchmark's (``benchmarks/handheld.py --parallax``)."""
    Hh, Wh = (photo.shape[0] // F) * F, (photo.shape[1] // F) * F
    photo, photo2 = photo[:Hh, :Wh].astype(np.float32), cv2.resize(photo2, (Wh, Hh)).astype(np.float32)
    h, w = Hh // F, Wh // F
    c = (F - 1) / 2
    centre = ((w - 1) / 2, (h - 1) / 2)
    if kind == "object":
        r = 0.18 * min(h, w)
        oc = np.array([rng.uniform(0.35, 0.65) * w, rng.uniform(0.35, 0.65) * h])

        def inside(x, y):
            return (x - oc[0]) ** 2 + (y - oc[1]) ** 2 <= r * r
    else:
        y0, slope = rng.uniform(0.55, 0.7) * h, rng.uniform(-0.15, 0.15)

        def inside(x, y):
            return y >= y0 + slope * (x - centre[0])

    bg, fg = [], []
    for k in range(n):
        if k == 0:
            A = np.hstack([np.eye(2), np.zeros((2, 1))])
            B = A.copy()
        else:
            A = _affine(rng, 3.0, 0.5, 0.005, centre)
            B = A.copy()
            if kind == "object":
                B[:, 2] += rng.uniform(-6, 6, 2)
            else:
                ang = rng.uniform(0, 2 * np.pi)
                B[:, 2] += rng.uniform(2, 5) * np.array([np.cos(ang), np.sin(ang)])
        bg.append(A)
        fg.append(B)
    # HR sample positions of a frame, in LR coordinates
    X, Y = np.meshgrid(np.arange(Wh, dtype=np.float64), np.arange(Hh, dtype=np.float64))
    u, v = (X - c) / F, (Y - c) / F
    frames = []
    for k in range(n):
        fx, fy = _apply(_inv(fg[k]), u, v)  # reference point under the moving layer's map
        on_fg = inside(fx, fy)
        bx, by = _apply(_inv(bg[k]), u, v)
        px, py = np.where(on_fg, fx, bx), np.where(on_fg, fy, by)
        mx, my = (F * px + c).astype(np.float32), (F * py + c).astype(np.float32)
        img_b = cv2.remap(photo, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        img_f = cv2.remap(photo2, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        img = np.where(on_fg[..., None], img_f, img_b)
        if k == 0:  # the reference: identity maps, the scene itself on the HR grid
            gt_hr, moving_hr = img / 255.0, on_fg
        if psf > 0:
            img = cv2.GaussianBlur(img, (0, 0), psf * F)
        lr = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) / 255.0
        lr = lr + rng.normal(0, noise, lr.shape)
        frames.append(np.clip(np.round(lr * 255), 0, 255).astype(np.uint8))
    # ground truth on the reference grid
    x, y = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    moving = inside(x, y)
    flow = np.zeros((n, 2, h, w))
    vis = np.zeros((n, h, w), bool)
    for k in range(n):
        sx, sy = (
            np.where(moving, _apply(fg[k], x, y)[0], _apply(bg[k], x, y)[0]),
            np.where(moving, _apply(fg[k], x, y)[1], _apply(bg[k], x, y)[1]),
        )
        flow[k, 0], flow[k, 1] = sx - x, sy - y
        # background points hidden by the moving layer in frame k
        qx, qy = _apply(_inv(fg[k]), sx, sy)
        hidden = (~moving) & inside(qx, qy)
        m = 4
        vis[k] = (~hidden) & (sx >= m) & (sx <= w - 1 - m) & (sy >= m) & (sy <= h - 1 - m)
    if hr:
        return np.stack(frames), flow, vis, moving, bg, gt_hr.astype(np.float64), moving_hr
    return np.stack(frames), flow, vis, moving, bg


# ----------------------------------------------------------------------------- methods


def _grey(frames_u8: np.ndarray) -> list[np.ndarray]:
    return [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames_u8]


def run_methods(frames_u8: np.ndarray, methods: list[str]) -> dict[str, tuple[np.ndarray, float]]:
    """``{method: (flow_src_ref (n, 2, h, w), CPU seconds)}`` (frame 0 = reference)."""
    from srtorch.registration import align_local, homography_flow, register_burst

    n, h, w = frames_u8.shape[:3]
    t = torch.from_numpy(frames_u8).permute(0, 3, 1, 2).float() / 255
    out: dict[str, tuple[np.ndarray, float]] = {"zero": (np.zeros((n, 2, h, w)), 0.0)}
    c0 = time.process_time()
    reg = register_burst(t, reference=0)
    H = reg.H_ref_src.to(torch.float32)
    t_reg = time.process_time() - c0
    if "homography" in methods:
        fl = homography_flow(torch.linalg.inv(H.double()), (h, w)).numpy()
        out["homography"] = (fl, t_reg)
    if "local" in methods:
        c0 = time.process_time()
        al = align_local(t, 0, H)
        out["local"] = (al.flow_src_ref.numpy().astype(np.float64), time.process_time() - c0 + t_reg)
    if "local_snap" in methods:
        c0 = time.process_time()
        al = align_local(t, 0, H, snap=0.25)
        out["local_snap"] = (al.flow_src_ref.numpy().astype(np.float64), time.process_time() - c0 + t_reg)
    if "local_noH" in methods:
        c0 = time.process_time()
        al = align_local(t, 0)
        out["local_noH"] = (al.flow_src_ref.numpy().astype(np.float64), time.process_time() - c0)
    grey = _grey(frames_u8)
    if "dis" in methods:
        c0 = time.process_time()
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        fl = np.zeros((n, 2, h, w))
        for k in range(1, n):
            fl[k] = dis.calc(grey[0], grey[k], None).transpose(2, 0, 1)
        out["dis"] = (fl, time.process_time() - c0)
    if "farneback" in methods:
        c0 = time.process_time()
        fl = np.zeros((n, 2, h, w))
        for k in range(1, n):
            fl[k] = cv2.calcOpticalFlowFarneback(grey[0], grey[k], None, 0.5, 3, 15, 3, 5, 1.2, 0).transpose(
                2, 0, 1
            )
        out["farneback"] = (fl, time.process_time() - c0)
    return out


def quality(args) -> dict:
    files = sorted((data_root() / "cbsd68").glob("*.png"))
    photos = files[args.offset : args.offset + args.photos]
    methods = ["homography", "local", "local_snap", "local_noH", "dis", "farneback"]
    rows = []
    for kind in ("object", "parallax"):
        for i, f in enumerate(photos):
            rng = np.random.default_rng(args.seed + 1000 * (kind == "parallax") + i)
            p1 = cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB)
            p2 = cv2.cvtColor(cv2.imread(str(files[(files.index(f) + 17) % len(files)])), cv2.COLOR_BGR2RGB)
            frames, gt, vis, moving, _ = make_burst(p1, p2, kind, args.frames, args.scale, rng)
            res = run_methods(frames, methods + ["zero"])
            row = {"kind": kind, "photo": f.name, "lr_size": list(frames.shape[1:3])}
            for m, (fl, cpu) in res.items():
                e = np.linalg.norm(fl[1:] - gt[1:], axis=1)  # (n-1, h, w)
                v = vis[1:]
                mv = v & moving[None]
                row[m] = {
                    "epe_all": float(e[v].mean()),
                    "epe_moving": float(e[mv].mean()),
                    "epe_static": float(e[v & ~moving[None]].mean()),
                    "outliers_1px_moving": float((e[mv] > 1).mean()),
                    "cpu_s": cpu,
                }
            rows.append(row)
            print(
                kind,
                f.name,
                " ".join(f"{m}:{row[m]['epe_all']:.3f}/{row[m]['epe_moving']:.3f}" for m in res),
                flush=True,
            )
    summary = {}
    for kind in ("object", "parallax"):
        rs = [r for r in rows if r["kind"] == kind]
        summary[kind] = {
            m: {
                k: float(np.mean([r[m][k] for r in rs]))
                for k in ("epe_all", "epe_moving", "epe_static", "outliers_1px_moving", "cpu_s")
            }
            for m in ["zero", *methods]
        }
    return {"rows": rows, "summary": summary}


# ----------------------------------------------------------------------------- speed


def _speed_one(n: int, mp: float, tile: int, snap: float | None = None) -> dict:
    from srtorch.registration import align_local

    torch.set_num_threads(1)
    side = int(round((mp * 1e6) ** 0.5))
    photo = cv2.imread(str(sorted((data_root() / "cbsd68").glob("*.png"))[0]))
    grey = cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255
    reps = (side // grey.shape[0] + 2, side // grey.shape[1] + 2)
    big = np.block(
        [[grey if (i + j) % 2 == 0 else grey[::-1, ::-1] for j in range(reps[1])] for i in range(reps[0])]
    )
    rng = np.random.default_rng(0)
    frames, Hs = [], []
    for k in range(n):
        d = rng.uniform(-3, 3, 2) if k else np.zeros(2)
        M = np.float32([[1, 0, 8 + d[0]], [0, 1, 8 + d[1]]])
        # frame_k(p) = big(p + 8 + d_k) = frame_0(p + d_k): H_ref_src is the translation by d_k
        frames.append(cv2.warpAffine(big, M, (side, side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP))
        H = np.eye(3)
        H[:2, 2] = d
        Hs.append(H)
    t = torch.from_numpy(np.stack(frames))[:, None]
    H = torch.tensor(np.stack(Hs), dtype=torch.float32)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    align_local(t[:2, :, :64, :64], 0, H[:2], tile=tile, snap=snap)  # warm-up (small)
    c0, w0 = time.process_time(), time.perf_counter()
    align_local(t, 0, H, tile=tile, snap=snap)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    peers = {}
    if n == 8 and tile == 16 and snap is None and abs(mp - 1.0) < 1e-9:  # OpenCV flows, same frames
        cv2.setNumThreads(1)
        g8 = [np.clip(f * 255, 0, 255).astype(np.uint8) for f in frames]
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        c1 = time.process_time()
        for k in range(1, n):
            dis.calc(g8[0], g8[k], None)
        peers["dis_medium_cpu_s"] = time.process_time() - c1
        c1 = time.process_time()
        for k in range(1, n):
            cv2.calcOpticalFlowFarneback(g8[0], g8[k], None, 0.5, 3, 15, 3, 5, 1.2, 0)
        peers["farneback_cpu_s"] = time.process_time() - c1
    return {
        **peers,
        "frames": n,
        "mp": side * side / 1e6,
        "tile": tile,
        "snap": snap,
        "cpu_s": cpu,
        "wall_s": wall,
        "peak_rss_growth_mib": (rss1 - rss0) / 1024,
        "burst_mib": t.numel() * 4 / 2**20,
    }


def speed(args) -> list[dict]:
    out = []
    cases = [(8, 1.0, 16, None), (8, 1.0, 16, 0.25), (8, 1.0, 32, None), (4, 1.0, 16, None)]
    cases += [(2, 1.0, 16, None), (8, 0.25, 16, None), (8, 2.0, 16, None)]
    for n, mp, tile, snap in cases:
        spec = f"{n},{mp},{tile},{snap}"
        cmd = [sys.executable, "-m", "benchmarks.handheld_align", "--speed-one", spec]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
        rec = json.loads(r.stdout.strip().splitlines()[-1])
        rec["loadavg"] = os.getloadavg()[0]
        print(rec, flush=True)
        out.append(rec)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--photos", type=int, default=8)
    ap.add_argument("--offset", type=int, default=0, help="first CBSD68 photo (sorted by name)")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--scale", type=int, default=2, help="scene resolution / LR resolution")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--speed-one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--name", default=None)
    args = ap.parse_args(argv)
    if args.speed_one:
        n, mp, tile, snap = args.speed_one.split(",")
        snap_v = None if snap == "None" else float(snap)
        print(json.dumps(_speed_one(int(n), float(mp), int(tile), snap_v)))
        return
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    meta = run_metadata()
    meta["loadavg_start"] = os.getloadavg()
    if args.speed:
        payload = {"meta": meta, "speed": speed(args)}
        name = args.name or "handheld_align_speed"
    else:
        payload = {"meta": meta, "args": vars(args), **quality(args)}
        name = args.name or "handheld_align"
    payload["meta"]["loadavg_end"] = os.getloadavg()
    print(json.dumps(payload.get("summary", {}), indent=1))
    save_json(name, payload)


if __name__ == "__main__":
    main()
