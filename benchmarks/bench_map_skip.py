"""`map`'s skipped backward passes, measured: seconds per iteration with and without them, in one
process on the same inputs, and the largest difference between the two fills.

    OMP_NUM_THREADS=1 python benchmarks/bench_map_skip.py --data prepared/bandai --windows 44

`map_objective.SKIP_GRADIENT_FREE` on: a likelihood direction no gradient reaches is scored
without autograd, and so are the frames before each direction's first hidden frame (their state
handed on); off: everything under autograd.  Test windows, paper protocol, right arm hidden, the
checkpoint's chosen settings from the joint Gaussian, bf16 and fp32.  Each figure: (wall of 11
iterations - wall of 1) / 10, after an untimed call (the first call also builds oneDNN's primitives,
which made round 10's figures too low).  The last line is JSON.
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
from graphmoglow.reconstruction import map_objective


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="mg-bandai2")
    p.add_argument("--windows", type=int, default=44)
    p.add_argument("--kind", default="paper")
    a = p.parse_args()
    model, info = load_checkpoint(a.checkpoint)
    data = load_prepared(a.data)
    clips = data.windows("test").astype(np.float32)[: a.windows]
    n, t_len, _ = clips.shape
    hidden = protocol_mask("right_arm", data.skeleton, n, t_len, model.history, a.kind, data.fps, 2)
    name, kw = parse_start(MAP_START)
    start, precision = fill_start(fit_baseline(name, data.clips("train"), kw, names=data.clip_names("train")), clips, hidden, "joint")
    rows = []
    for bf16 in (True, False):
        outs, per = {}, {}
        for skip in (True, False):
            map_objective.SKIP_GRADIENT_FREE = skip
            walls = []
            warm = chosen_map_config(model, info, steps=1, tol=0.0, bf16=bf16)
            map_impute(model, clips, hidden, start, warm, start_precision=precision)  # oneDNN builds its primitives
            for steps in (1, 11):
                cfg = chosen_map_config(model, info, steps=steps, tol=0.0, bf16=bf16)
                t0 = time.perf_counter()
                outs[skip], _ = map_impute(model, clips, hidden, start, cfg, start_precision=precision)
                walls.append(time.perf_counter() - t0)
            per[skip] = (walls[1] - walls[0]) / 10
        row = {"bf16": bf16, "skip_s_per_it": round(per[True], 4), "no_skip_s_per_it": round(per[False], 4),
               "speedup": round(per[False] / per[True], 2), "max_diff_cm": float(np.abs(outs[True] - outs[False]).max())}
        rows.append(row)
        print(json.dumps(row), flush=True)
    map_objective.SKIP_GRADIENT_FREE = True
    print(json.dumps({"benchmark": "map_skip", "cpu": cpu_name(), "threads": torch.get_num_threads(), "windows": n,
                      "kind": a.kind, "rows": rows}))


if __name__ == "__main__":
    main()
