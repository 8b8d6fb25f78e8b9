"""Dissertation Fig. 12: a white patch on black dimmed from 1 to 0; cornerness at its corner.

Harris falls as v^4; CIFT R_area (about linearly) and R_max (flat down to v ~ 0.15) hold.
The image is used as given (``normalization="none"``, as in the figure; with the default
min-max normalisation every v > 0 gives the same response). Writes
``benchmarks/results/features_fig12.json`` and ``features_fig12.png``.

Run: ``python -m benchmarks.features_fig12``.
"""

from __future__ import annotations

import torch

from benchmarks.common import RESULTS, save_json
from srtorch.features import cift_response, harris_response


def main() -> None:
    vs = torch.linspace(1.0, 0.0, 41)
    img = torch.zeros(len(vs), 1, 32, 32, dtype=torch.float64)
    img[:, 0, 12:, 12:] = vs.view(-1, 1, 1).double()
    h = harris_response(img)[:, 0, 12, 12]
    out = cift_response(img, normalization="none")
    ra, rm = out.r_area[:, 0, 12, 12], out.r_max[:, 0, 12, 12]
    rel = {
        "harris": (h / h[0]).tolist(),
        "cift_r_area": (ra / ra[0]).tolist(),
        "cift_r_max": (rm / rm[0]).tolist(),
    }
    save_json("features_fig12", {"intensity": vs.tolist(), "relative_response": rel})
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        for k, lab in (("harris", "Harris R"), ("cift_r_area", "CIFT R_area"), ("cift_r_max", "CIFT R_max")):
            ax.plot(vs.tolist(), rel[k], label=lab)
        ax.set_xlabel("patch intensity")
        ax.set_ylabel("response / response at 1")
        ax.invert_xaxis()
        ax.legend()
        ax.set_title("Fig. 12: white patch dimmed from 1 to 0")
        fig.tight_layout()
        fig.savefig(RESULTS / "features_fig12.png", dpi=120)
    except ImportError:  # pragma: no cover
        pass
    for v in (0.5, 0.25, 0.1, 0.05):
        i = int((vs - v).abs().argmin())
        a, m = rel["cift_r_area"][i], rel["cift_r_max"][i]
        print(f"v={v}: harris {rel['harris'][i]:.2e} R_area {a:.3f} R_max {m:.3f}")


if __name__ == "__main__":
    main()
