"""What the style experts cost `map` on a batch of takes: the default fill (the engine, each take
filled by its gated expert) against the checkpoint's own flow alone (`--map-set
style_experts=false`), same takes, same start, same process, alternated.

    OMP_NUM_THREADS=1 python benchmarks/bench_map_experts.py --data prepared/bandai --kinds gap0.5,gap1 --workers 2

A batch whose takes pick k styles runs as k smaller batches (`experts.fill_by_style`), and a
batch under `map_optimise.BF16_MIN_BATCH` takes runs in float32.  Each figure: (wall of
`--steps` iterations - wall of 1) / (steps - 1) per iteration, and the setup (the wall of one
iteration less one iteration: the gate's forward passes, the experts' builds, the crops);
test windows (every `--every`-th), the checkpoint's chosen settings and carried start.  The
last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from graphmoglow.checkpoint import load_checkpoint
from graphmoglow.data import load_prepared
from graphmoglow.masks import protocol_mask
from graphmoglow.precision import cpu_name, resolve_precision
from graphmoglow.reconstruction import chosen_map_config, fill_start
from graphmoglow.reconstruction.engine import reconstruct
from graphmoglow.reconstruction.experts import experts_of, picked_styles
from graphmoglow.reconstruction.starts import baseline_from_carried


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="mg-bandai2")
    p.add_argument("--kinds", default="gap0.5,gap1")
    p.add_argument("--setting", default="right_arm")
    p.add_argument("--every", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--steps", type=int, default=16, help="iterations timed per mode (>= 2)")
    p.add_argument("--repeats", type=int, default=2, help="alternations of the two modes")
    a = p.parse_args()
    model, info = load_checkpoint(a.checkpoint)
    experts = experts_of(model, info)
    if experts is None:
        p.error(f"{a.checkpoint} carries no style experts")
    data = load_prepared(a.data)
    clips = data.windows("test")[:: a.every].astype(np.float32)
    filler = baseline_from_carried(info["map_start"])
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    rows = []
    for kind in a.kinds.split(","):
        hidden = protocol_mask(a.setting, data.skeleton, len(clips), clips.shape[1], model.history, kind, data.fps, 2)
        metric = chosen_map_config(model, info).anchor_metric
        start, precision = fill_start(filler, clips, hidden, metric)
        styles = picked_styles(filler)
        walls: dict[str, list[list[float]]] = {"model": [], "experts": []}
        extras: dict = {}
        for _ in range(a.repeats):
            for mode in walls:
                pair = []
                for steps in (1, a.steps):
                    cfg = chosen_map_config(model, info, steps=steps, tol=0.0, bf16=bf16 or None, workers=a.workers,
                                            style_experts=mode == "experts")
                    extras = {}
                    t0 = time.perf_counter()
                    reconstruct(model, clips, hidden, "map", start=start, map_config=cfg, start_precision=precision,
                                experts=experts if mode == "experts" else None,
                                styles=styles if mode == "experts" else None, extras=extras)
                    pair.append(time.perf_counter() - t0)
                walls[mode].append(pair)
        row = {"kind": kind, "setting": a.setting, "windows": len(clips), "workers": a.workers}
        for mode, pairs in walls.items():
            per_it = float(np.median([(b - s) / (a.steps - 1) for s, b in pairs]))
            row[f"{mode}_s_per_iteration"] = round(per_it, 4)
            row[f"{mode}_setup_s"] = round(float(np.median([s for s, _ in pairs])) - per_it, 2)
        row["ratio_per_iteration"] = round(row["experts_s_per_iteration"] / row["model_s_per_iteration"], 3)
        row["groups"] = len(set(extras.get("map_filled_by", [])))  # the last run was the experts'; None = the model
        row["default_steps"] = chosen_map_config(model, info).steps
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps({"benchmark": "map_experts", "checkpoint": a.checkpoint, "cpu": cpu_name(), "bf16": bf16,
                      "cores": os.cpu_count(), "rows": rows}))


if __name__ == "__main__":
    main()
