"""Which precision suits `map` at which batch size: seconds per iteration in bf16 and in fp32,
per batch size (takes optimised together) and gap kind, in one process on the same inputs.

    OMP_NUM_THREADS=1 python benchmarks/bench_map_precision.py --data prepared/bandai \
        --checkpoint mg-bandai2 --batches 1,4,8,16,48 --kinds gap1,paper

bf16 runs the LSTMs' arithmetic faster where the CPU has AMX, but costs a fixed amount per call
(the frozen weights are cast again at every call), so small batches run faster in fp32;
`map_optimise.BF16_MIN_BATCH` is the batch size from which `map` keeps bf16, read from this
benchmark.  Each figure: (wall of `--steps` iterations - wall of 1) / (steps - 1), test windows,
right arm hidden, the checkpoint's chosen settings from the joint Gaussian.  The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from graphmoglow.checkpoint import load_checkpoint
from graphmoglow.data import load_prepared
from graphmoglow.masks import protocol_mask
from graphmoglow.precision import cpu_name
from graphmoglow.reconstruction import MAP_START, chosen_map_config, fill_start, fit_baseline, map_impute, parse_start
from graphmoglow.reconstruction import map_optimise


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="mg-bandai2")
    p.add_argument("--batches", default="1,4,8,16,48")
    p.add_argument("--kinds", default="gap1,paper")
    p.add_argument("--steps", type=int, default=6)
    a = p.parse_args()
    model, info = load_checkpoint(a.checkpoint)
    data = load_prepared(a.data)
    windows = data.windows("test").astype(np.float32)
    name, kw = parse_start(MAP_START)
    filler = fit_baseline(name, data.clips("train"), kw, names=data.clip_names("train"))
    map_optimise.BF16_MIN_BATCH = 0  # measure bf16 at every size
    warm = protocol_mask("right_arm", data.skeleton, 2, windows.shape[1], model.history, "gap1", data.fps, 2)
    for bf16 in (True, False):  # the first calls of a process pay one-off costs: not timed
        map_impute(model, windows[:2], warm, fill_start(filler, windows[:2], warm, "joint")[0],
                   chosen_map_config(model, info, steps=2, bf16=bf16, anchor_metric="euclidean"))
    rows = []
    for kind in a.kinds.split(","):
        for size in (int(b) for b in a.batches.split(",")):
            clips = windows[:size]
            hidden = protocol_mask("right_arm", data.skeleton, size, clips.shape[1], model.history, kind, data.fps, 2)
            start, precision = fill_start(filler, clips, hidden, "joint")
            per = {}
            for label, bf16 in (("bf16", True), ("fp32", False)):
                walls = []
                for steps in (1, a.steps):
                    cfg = chosen_map_config(model, info, steps=steps, tol=0.0, bf16=bf16, batch_size=size)
                    t0 = time.perf_counter()
                    map_impute(model, clips, hidden, start, cfg, start_precision=precision)
                    walls.append(time.perf_counter() - t0)
                per[label] = (walls[1] - walls[0]) / (a.steps - 1)
            row = {"kind": kind, "batch": size, "bf16_s_per_it": round(per["bf16"], 4),
                   "fp32_s_per_it": round(per["fp32"], 4), "fp32_over_bf16": round(per["fp32"] / per["bf16"], 2)}
            rows.append(row)
            print(f"{kind:6s} batch {size:3d}: bf16 {per['bf16'] * 1e3:6.0f} ms/it, fp32 {per['fp32'] * 1e3:6.0f} ms/it, "
                  f"fp32/bf16 {row['fp32_over_bf16']:.2f}", flush=True)
    print(json.dumps({"benchmark": "map_precision", "cpu": cpu_name(), "threads": torch.get_num_threads(), "rows": rows}))


if __name__ == "__main__":
    main()
