"""Does `map`'s fill gain from shrinking it back toward its start?  fill(a) = start + a (map - start).

A flow's `map` fill is the mode of its density, and round 14 found it more likely than the truth
in every validation window: the mode overshoots.  Blending with the joint Gaussian's fill (its
start) is the simplest estimator between the two.  For each model and paper-protocol cell (every
--every-th validation window, seed-1 masks, the model's chosen settings, unguarded, from the
carried start) this prints the error of fill(a) for each a in --alphas, and the ratio to a = 1
(`map` itself).  The last line is JSON (also written to --out).

    OMP_NUM_THREADS=1 python experiments/shrink_fill.py --data prepared/bandai \
        --model mg-bandai2 --every 3 --out docs/results/shrink_fill_val_round17.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.checkpoint import load_checkpoint  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import cpu_name, resolve_precision  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", action="append", required=True, help="NAME=PATH or a shipped name; repeatable")
    ap.add_argument("--start-from", default="mg-bandai2", help="the shipped file whose carried start is used")
    ap.add_argument("--kinds", default="paper")
    ap.add_argument("--joints", default="right_arm,left_leg,right_arm+left_leg,random4")
    ap.add_argument("--alphas", default="0.5,0.6,0.7,0.8,0.85,0.9,0.95,1.0,1.1")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--split", default="val")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    w = data.windows(a.split).astype(np.float32)[:: a.every]
    alphas = [float(x) for x in a.alphas.split(",")]
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    _, start_info = load_checkpoint(a.start_from)
    start_filler = baseline_from_carried(start_info["map_start"])
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "precision": "bf16" if bf16 else "fp32",
              "split": a.split, "windows": int(len(w)), "alphas": alphas, "rows": []}
    for item in a.model:
        name, path = item.split("=", 1) if "=" in item else (item, item)
        model, info = load_checkpoint(path)
        model.eval()
        model.set_bf16(bf16)
        cfg = chosen_map_config(model, info, bf16=bf16 or None, workers=1)
        for kind in a.kinds.split(","):
            for joints in a.joints.split(","):
                hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
                metric = cfg.anchor_metric if cfg.uses_precision else None
                start, precision = fill_start(start_filler, w, hidden, metric)
                t0 = time.perf_counter()
                filled, _ = map_impute(model, w, hidden, start, cfg, start_precision=precision)
                seconds = time.perf_counter() - t0
                errors = {x: float(_per_window(start + x * (filled - start), w, hidden).mean()) for x in alphas}
                row = {"model": name, "kind": kind, "joints": joints, "map_s": round(seconds, 1),
                       "start_cm": float(_per_window(start, w, hidden).mean()), "cm": errors,
                       "ratio_to_map": {x: e / errors[1.0] for x, e in errors.items()} if 1.0 in errors else {}}
                result["rows"].append(row)
                print(f"{name:10s} {kind:6s} {joints:20s} start {row['start_cm']:.3f} "
                      + " ".join(f"{x:g}:{e:.3f}" for x, e in errors.items()), flush=True)
    save_json(Path(a.out), result)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
