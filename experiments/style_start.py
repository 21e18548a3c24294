"""Round 20: `map` from the style mixture (``style_gaussian``) against `map` from the joint Gaussian.

The shipped MG fills windows of a split with its kind's chosen `map` settings (the chosen mirror
average included, unguarded, one batch) twice: from the joint Gaussian its file carries, and from
``style_gaussian`` fitted on the same prepared folder's training split (clip names give the styles).
Printed per setting: both starts' errors and both fills' (cm), each as a ratio to the joint
Gaussian (the best classical fill), and how many windows each style component filled; the last
line is JSON (also written to --out).  Every --every-th window, seed-1 masks (`masks.protocol_mask`).

    OMP_NUM_THREADS=1 python experiments/style_start.py --data prepared/bandai --split val \
        --kinds paper,gap0.25 --out docs/results/style_start_val_a_round20.json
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
from graphmoglow.reconstruction.job import parse_map_sets  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried, fit_baseline  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--model", default="mg-bandai2")
    ap.add_argument("--style-set", action="append", default=[], metavar="KEY=VALUE",
                    help="a StyleGaussianFiller argument (JSON value), e.g. margin=0.1")
    ap.add_argument("--map-set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--kinds", default="paper,gap0.25,gap0.5,gap1")
    ap.add_argument("--joints", default="right_arm,left_leg,right_arm+left_leg,random4")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--map-from", default="joint,style",
                    help="the starts `map` runs from (round 22: style alone, the shipped start's map taken from round 20's run)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    w = data.windows(a.split).astype(np.float32)[:: a.every]
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    model, info = load_checkpoint(a.model)
    model.eval()
    model.set_bf16(bf16)
    cfg = chosen_map_config(model, info, **parse_map_sets(a.map_set), bf16=bf16 or None, workers=1)
    metric = cfg.anchor_metric if cfg.uses_precision else None
    params = {k: json.loads(v) for k, v in (s.split("=", 1) for s in a.style_set)}
    t0 = time.perf_counter()
    starts = {"joint": baseline_from_carried(info["map_start"]),
              "style": fit_baseline("style_gaussian", data.clips("train"), params, names=data.clip_names("train"))}
    groups = ["all", *starts["style"].groups]
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "precision": "bf16" if bf16 else "fp32",
              "split": a.split, "windows": int(len(w)), "style_params": params, "map_set": parse_map_sets(a.map_set),
              "style_fit_s": round(time.perf_counter() - t0, 1), "groups": groups, "rows": []}
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
            row = {"kind": kind, "joints": joints}
            for name, filler in starts.items():
                t0 = time.perf_counter()
                start, precision = fill_start(filler, w, hidden, metric)
                row[f"{name}_start_s"] = round(time.perf_counter() - t0, 1)
                if name == "style":
                    row["filled_by"] = dict(zip(groups, np.bincount(filler.last_choice, minlength=len(groups)).tolist()))
                row[f"{name}_start_cm"] = float(_per_window(start, w, hidden).mean())
                if name not in a.map_from.split(","):
                    continue
                t0 = time.perf_counter()
                filled, _ = map_impute(model, w, hidden, start, cfg, start_precision=precision)
                row[f"{name}_map_s"] = round(time.perf_counter() - t0, 1)
                row[f"{name}_map_cm"] = float(_per_window(filled, w, hidden).mean())
            base = row["joint_start_cm"]
            for key in ("style_start", "joint_map", "style_map"):
                if f"{key}_cm" in row:
                    row[f"{key}_ratio"] = row[f"{key}_cm"] / base
            result["rows"].append(row)
            maps = ", ".join(f"from {n} {row[f'{n}_map_ratio']:.3f}" for n in ("joint", "style") if f"{n}_map_ratio" in row)
            print(f"{kind:7s} {joints:20s} joint {base:.3f} cm | style start {row['style_start_ratio']:.3f} | "
                  f"map: {maps} | {row['filled_by']}", flush=True)
    save_json(Path(a.out), result)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
