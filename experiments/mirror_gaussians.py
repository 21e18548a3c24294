"""Round 24: do the Gaussians fill better when fitted on the training clips and their mirror images?

The flow trains on mirrored clips (p = 0.5); the joint Gaussian and the style mixture were fitted
on the clips alone.  A mirror image (`features.mirror`: left and right swapped, x and the lateral
controls negated) doubles the windows each covariance is estimated from, at the price of a
left-right symmetry the motion may not have.  Per setting (every --every-th validation window,
seed-1 masks, `masks.protocol_mask`): each baseline's error fitted on the clips, and fitted on the
clips plus their mirror images (a mirror image keeps its clip's style name), as a ratio to the
plain fit; the last line is JSON (also written to --out).

    OMP_NUM_THREADS=1 python experiments/mirror_gaussians.py --data prepared/bandai \
        --baseline joint_gaussian --out docs/results/mirror_gaussians_val_joint_round24.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from graphmoglow.atomic import save_json
from graphmoglow.data import load_prepared
from graphmoglow.features import mirror
from graphmoglow.masks import protocol_mask
from graphmoglow.metrics.errors import hidden_marker_error
from graphmoglow.precision import cpu_name
from graphmoglow.reconstruction.starts import fit_baseline


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--baseline", default="joint_gaussian", choices=("joint_gaussian", "style_gaussian"))
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--kinds", default="paper,gap0.25,gap0.5,gap1")
    ap.add_argument("--joints", default="right_arm,left_leg,right_arm+left_leg,random4")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    train, names = data.clips("train"), data.clip_names("train")
    val = data.windows("val")[:: a.every].astype(np.float64)
    t0 = time.perf_counter()
    plain = fit_baseline(a.baseline, train, None, names=names)
    mirrored = fit_baseline(a.baseline, train + [mirror(c, data.skeleton) for c in train], None, names=names + names)
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "split": "val", "windows": int(len(val)),
              "baseline": a.baseline, "fit_s": round(time.perf_counter() - t0, 1), "rows": []}
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(val), val.shape[1], 10, kind, data.fps, 1)
            err = [hidden_marker_error(f.fill(val, hidden), val, hidden)["mean_cm"] for f in (plain, mirrored)]
            result["rows"].append({"kind": kind, "joints": joints, "plain_cm": err[0], "mirrored_cm": err[1],
                                   "ratio": err[1] / err[0]})
            print(f"{kind:8s} {joints:20s} plain {err[0]:.3f} cm  with mirror images {err[1]:.3f} "
                  f"({err[1] / err[0]:.3f})", flush=True)
    result["total_s"] = round(time.perf_counter() - t0, 1)
    save_json(Path(a.out), result)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
