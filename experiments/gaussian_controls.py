"""Round 22: the joint Gaussian and the style mixture conditioned on the root's controls as well.

The controls (sideways, forward and rotational velocity of the root) are observed in every take
a fill meets -- `map`'s flows condition on them too -- but the Gaussians modelled the pose alone.
With ``controls=True`` each frame's vector holds them as three more coordinates that are never
hidden (`baselines.window._WindowFiller`).  Per setting (the paper protocol and centred 0.25 / 0.5
/ 1 s gaps x right arm, left leg, both, 4 random; seed-1 masks, every --every-th window of
--split) this fills with the chosen ``joint_gaussian`` and ``style_gaussian`` without and with
the controls, all fitted on the training split, and writes the errors (cm) and their ratios.

    OMP_NUM_THREADS=1 python experiments/gaussian_controls.py --data prepared/bandai --out docs/results/gaussian_controls_val_round22.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.starts import fit_baseline  # noqa: E402
from graphmoglow.reconstruction.chosen import BASELINE_PARAMS  # noqa: E402

KINDS = ("paper", "gap0.25", "gap0.5", "gap1")
JOINTS = ("right_arm", "left_leg", "right_arm+left_leg", "random4")
FILLS = ("joint_gaussian", "style_gaussian")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--joints", default=",".join(JOINTS))
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    train, names = data.clips("train"), data.clip_names("train")
    fillers, fit_s = {}, {}
    for name in FILLS:
        for controls in (False, True):
            t0 = time.perf_counter()
            params = {**BASELINE_PARAMS[name], "controls": controls}
            fillers[name, controls] = fit_baseline(name, train, params, names=names)
            fit_s[f"{name}{'+controls' if controls else ''}"] = round(time.perf_counter() - t0, 1)
    w = data.windows(a.split).astype(np.float64)[:: a.every]
    rows = []
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], 10, kind, data.fps, a.seed)
            row = {"kind": kind, "joints": joints}
            for (name, controls), filler in fillers.items():
                t0 = time.perf_counter()
                row[f"{name}{'+controls' if controls else ''}_cm"] = float(_per_window(filler.fill(w, hidden), w, hidden).mean())
                row[f"{name}{'+controls' if controls else ''}_s"] = round(time.perf_counter() - t0, 1)
            for name in FILLS:
                row[f"{name}_ratio"] = row[f"{name}+controls_cm"] / row[f"{name}_cm"]
            row["style+controls_over_joint_gaussian"] = row["style_gaussian+controls_cm"] / row["joint_gaussian_cm"]
            rows.append(row)
            print(kind, joints, " ".join(f"{k} {v:.4f}" for k, v in row.items() if k.endswith(("_cm", "ratio"))), flush=True)
    summary = {name: {"mean_ratio": float(np.mean([r[f"{name}_ratio"] for r in rows])),
                      "min_ratio": float(np.min([r[f"{name}_ratio"] for r in rows])),
                      "max_ratio": float(np.max([r[f"{name}_ratio"] for r in rows]))} for name in FILLS}
    save_json(Path(a.out), {"command": " ".join(["python", *sys.argv]), "split": a.split, "every": a.every,
                            "seed": a.seed, "windows": int(len(w)), "fit_s": fit_s, "rows": rows, "summary": summary})
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
