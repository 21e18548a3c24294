"""Choose ``joint_gaussian``'s window half-width and ridge on the validation split (round 6).

For each (h, ridge) of the grid: the hidden-marker error (cm) on the validation windows for the
right arm, the left leg, both and 4 random markers, hidden in the first 10 frames (the paper's
protocol) and in gaps of 0.25 / 0.5 / 1 / 2 s centred in the window (`masks.protocol_mask`,
mask seed 1 as choose_baselines' validation masks).  The whole window is filled at once (no crop:
the joint fill reaches past its window through the chain of windows).  Prints each setting's
error and its ratio to ``st_gaussian`` (h 8, ridge 1e-4 cm^2, the parameters the gap table
uses), then the chosen (h, ridge): the one with the lowest mean ratio, or with --within F the
narrowest window (then the smallest ridge) whose mean ratio is within F of the lowest (a wider
window costs time and checkpoint size: each step past the bar must earn its 3 %); writes JSON.

    python experiments/choose_joint_gaussian.py --data prepared/bandai_v2 --out out/round6/joint_val.json
    python experiments/choose_joint_gaussian.py --data prepared/bandai --every 3 --half-widths 12,16,20,24,28 \
        --ridges 1e-4 --within 0.03 --out docs/results/joint_gaussian_window_val_round21.json   # round 21
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from graphmoglow.atomic import save_json
from graphmoglow.data import load_prepared
from graphmoglow.masks import protocol_mask
from graphmoglow.metrics.errors import hidden_marker_error
from graphmoglow.reconstruction.starts import fit_baseline

JOINTS = ("right_arm", "left_leg", "right_arm+left_leg", "random4")
KINDS = ("paper", "gap0.25", "gap0.5", "gap1", "gap2")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--every", type=int, default=1, help="every k-th validation window")
    ap.add_argument("--half-widths", default="4,8,12")
    ap.add_argument("--ridges", default="1e-4,1e-3,1e-2,1e-1")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--within", type=float, default=0.0,
                    help="choose the narrowest window whose mean ratio is within this fraction of the lowest")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    train = data.clips("train")
    val = data.windows("val")[:: a.every].astype(np.float64)
    n, t_len, _ = val.shape
    m = data.skeleton.n_joints
    st = fit_baseline("st_gaussian", train, {"half_width": 8, "ridge_cm2": 1e-4})
    joint = fit_baseline("joint_gaussian", train, {"half_width": 8, "ridge_cm2": 1e-4})
    grid = [(int(h), float(r)) for h in a.half_widths.split(",") for r in a.ridges.split(",")]
    rows, t0 = [], time.time()
    for kind in a.kinds.split(","):
        for joints in JOINTS:
            hidden = protocol_mask(joints, data.skeleton, n, t_len, 10, kind, data.fps, a.seed)
            base = hidden_marker_error(st.fill(val, hidden), val, hidden)["mean_cm"]
            for h, r in grid:
                joint.half_width, joint.ridge_cm2 = h, r
                err = hidden_marker_error(joint.fill(val, hidden), val, hidden)["mean_cm"]
                rows.append({"kind": kind, "joints": joints, "half_width": h, "ridge_cm2": r, "error_cm": err,
                             "st_gaussian_cm": base, "ratio": err / base})
                print(f"{kind:8s} {joints:20s} h {h:2d} r {r:<6g} joint {err:.3f} st {base:.3f} "
                      f"ratio {err / base:.3f} ({time.time() - t0:.0f} s)", flush=True)
            save_json(Path(a.out), {"data": a.data, "split": "val", "every": a.every, "n_windows": n,
                                    "seed": a.seed, "rows": rows})
    mean = {g: float(np.mean([r["ratio"] for r in rows if (r["half_width"], r["ridge_cm2"]) == g])) for g in grid}
    lowest = min(mean.values())
    best = min(g for g, v in mean.items() if v <= lowest * (1 + a.within))  # (h, ridge): the narrowest first
    for g, v in sorted(mean.items()):
        print(f"h {g[0]:2d} ridge {g[1]:<6g} mean ratio to st_gaussian {v:.3f}" + ("  <- chosen" if g == best else ""))
    save_json(Path(a.out), {"data": a.data, "split": "val", "every": a.every, "n_windows": n, "seed": a.seed,
                            "rows": rows, "mean_ratio": [[h, r, v] for (h, r), v in mean.items()], "within": a.within,
                            "chosen": {"half_width": best[0], "ridge_cm2": best[1]}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
