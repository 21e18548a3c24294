"""Trained flows (runs' checkpoints) against the shipped one they would replace, on validation:
exact NLL, and `map`'s error per setting with all under the same start, settings and precision.

The candidate has no start of its own (a run's checkpoint carries none): both fill from the
joint Gaussian the shipped file carries (fitted on the same training split), with the kind's
chosen `map` settings (`chosen.MAP_SETTINGS`), unguarded, one batch, every --every-th validation
window, seed-1 masks.  Printed per setting: each model's error (cm), seconds, and the ratio
candidate / shipped; the last line is JSON (also written to --out).  `--candidate` may be given
more than once, as NAME=PATH (a plain path is named "candidate").  `--map-set KEY=VALUE` (as
`reconstruct`'s) changes a chosen setting for every model, the shipped one included.

    OMP_NUM_THREADS=1 python experiments/candidate_mg.py --data prepared/bandai \
        --candidate out/wide/mg192/best.pt --shipped mg-bandai2 --every 3 \
        --out docs/results/wide_mg_val_round15.json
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
from graphmoglow.metrics.errors import dataset_nll  # noqa: E402
from graphmoglow.precision import cpu_name, resolve_precision  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402
from graphmoglow.reconstruction.job import parse_map_sets  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--candidate", required=True, action="append",
                    help="a run's checkpoint (best.pt), or NAME=PATH; repeatable")
    ap.add_argument("--shipped", default="mg-bandai2")
    ap.add_argument("--map-set", action="append", default=[], metavar="KEY=VALUE",
                    help="a MapConfig field over the chosen settings, for every model")
    ap.add_argument("--kinds", default="paper")
    ap.add_argument("--joints", default="right_arm,left_leg,right_arm+left_leg,random4")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    w = data.windows("val").astype(np.float32)[:: a.every]
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    overrides = parse_map_sets(a.map_set)
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "precision": "bf16" if bf16 else "fp32",
              "map_set": overrides,
              "windows": int(len(w)), "models": {}, "rows": []}
    models = {}  # name -> (flow at the run's precision, its map settings)
    candidates = [c.split("=", 1) if "=" in c else ("candidate", c) for c in a.candidate]
    names = [n for n, _ in candidates]
    if len(set(names)) != len(names) or "shipped" in names:
        ap.error("--candidate names must be distinct and not 'shipped'")
    for name, path in [("shipped", a.shipped), *candidates]:
        model, info = load_checkpoint(path)
        model.eval()
        model.set_bf16(False)  # the NLL in fp32, as `graphmoglow nll --precision fp32`
        nll = dataset_nll(model, data.windows("val"))
        model.set_bf16(bf16)
        models[name] = (model, chosen_map_config(model, info, **overrides, bf16=bf16 or None, workers=1))
        if name == "shipped":
            start_filler, history = baseline_from_carried(info["map_start"]), model.history
        result["models"][name] = {"path": path, "step": info.get("step"), "params": sum(p.numel() for p in model.parameters()),
                                  "hidden": info["model_config"]["hidden"], "val_nll": nll["nats_per_dim"]}
        print(name, result["models"][name], flush=True)
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], history, kind, data.fps, 1)
            row, starts = {"kind": kind, "joints": joints}, {}
            for name, (model, cfg) in models.items():
                metric = cfg.anchor_metric if cfg.uses_precision else None
                if metric not in starts:  # one start per anchor metric (the same for two MGs)
                    starts[metric] = fill_start(start_filler, w, hidden, metric)
                start, precision = starts[metric]
                row["start_cm"] = float(_per_window(start, w, hidden).mean())
                t0 = time.perf_counter()
                filled, _ = map_impute(model, w, hidden, start, cfg, start_precision=precision)
                row[f"{name}_s"] = round(time.perf_counter() - t0, 1)
                row[f"{name}_cm"] = float(_per_window(filled, w, hidden).mean())
            line = f"{kind:6s} {joints:20s} start {row['start_cm']:.3f} | shipped {row['shipped_cm']:.3f} cm {row['shipped_s']:6.1f} s"
            for name in names:
                row[f"{name}_ratio" if len(names) > 1 else "ratio"] = ratio = row[f"{name}_cm"] / row["shipped_cm"]
                line += f" | {name} {row[f'{name}_cm']:.3f} cm {row[f'{name}_s']:6.1f} s ({ratio:.3f}x)"
            result["rows"].append(row)
            print(line, flush=True)
    save_json(Path(a.out), result)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
