"""`map` gap filling speed: seconds per setting for a split's windows, per torch thread count and workers.

    python benchmarks/bench_map.py --data prepared/bandai_v2 --checkpoint out/cpu/mg/best.pt \
        --kinds paper,gap0.25,gap1 --threads 1,2 --steps 30

For each setting (gap kind x marker set, as `experiments/gap_table.py` builds them; seed 2): the
joint Gaussian start (`reconstruction.chosen.MAP_START`, fitted once on the training split by
`starts.fit_baseline`), then `reconstruction.map_impute` with the checkpoint's chosen settings
(`reconstruction.chosen_map_config`), but
1 and `--steps` iterations and no early stop, once per thread count (one batch at a time) and per
`MapConfig.workers` (batches side by side, one thread each); their difference is the
cost of an iteration alone.  It is constant for a setting (the crop length and batch are fixed),
so the default's full run costs fill + setup + iterations x seconds per iteration -- printed as
``full_s`` beside the measured figures (an early stop only shortens it).
All thread counts run in one process, on the same inputs: compare them as ratios.

The last line printed is a JSON object with one row per setting and thread count.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from graphmoglow.checkpoint import load_checkpoint
from graphmoglow.data import load_prepared
from graphmoglow.masks import protocol_mask
from graphmoglow.precision import add_precision_arguments, cpu_name, resolve_precision
from graphmoglow.reconstruction import MAP_START, chosen_map_config, fill_start, fit_baseline, map_impute, parse_start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="a prepared dataset (graphmoglow prepare)")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--kinds", default="paper,gap0.25,gap1")
    p.add_argument("--settings", default="right_arm")
    p.add_argument("--threads", default="1,2", help="torch thread counts, comma-separated (one batch at a time)")
    p.add_argument("--workers", default="2", help="MapConfig.workers values > 1, comma-separated (batches side "
                                                  "by side, one thread each)")
    p.add_argument("--steps", type=int, default=21, help="iterations timed per setting and thread count (>= 2)")
    p.add_argument("--seed", type=int, default=2)
    add_precision_arguments(p)
    args = p.parse_args()
    if args.steps < 2:
        p.error("--steps must be >= 2")

    model, info = load_checkpoint(args.checkpoint)
    data = load_prepared(args.data)
    clips = data.windows(args.split).astype(np.float32)
    n, t_len, _ = clips.shape
    name, kwargs = parse_start(MAP_START)
    t0 = time.perf_counter()
    filler = fit_baseline(name, data.clips("train"), kwargs, names=data.clip_names("train"))
    fit_s = time.perf_counter() - t0
    default = chosen_map_config(model, info)
    bf16 = resolve_precision(args.precision, "cpu") == "bf16"
    rows = []
    for kind in args.kinds.split(","):
        for spec in args.settings.split(","):
            hidden = protocol_mask(spec, data.skeleton, n, t_len, model.history, kind, data.fps, args.seed)
            modes = [(int(k), 1) for k in args.threads.split(",")] + [
                (1, int(w)) for w in args.workers.split(",") if w and int(w) > 1]
            for threads, workers in modes:
                torch.set_num_threads(threads)
                t0 = time.perf_counter()
                start, precision = fill_start(filler, clips, hidden, default.anchor_metric)
                fill_s = time.perf_counter() - t0
                walls = []
                for steps in (1, args.steps):  # the difference: the iterations alone, without the setup
                    cfg = chosen_map_config(model, info, steps=steps, tol=0.0, bf16=bf16, workers=workers)
                    t0 = time.perf_counter()
                    map_impute(model, clips, hidden, start, cfg, start_precision=precision)
                    walls.append(time.perf_counter() - t0)
                per_it = (walls[1] - walls[0]) / (args.steps - 1)
                setup = walls[0] - per_it
                row = {"kind": kind, "setting": spec, "threads": threads, "workers": workers, "windows": n, "fill_s": round(fill_s, 2),
                       "setup_s": round(setup, 2), "s_per_iteration": round(per_it, 4),
                       "default_steps": default.steps, "full_s": round(fill_s + setup + per_it * default.steps, 1)}
                rows.append(row)
                print(f"{kind:8s} {spec:12s} threads {threads} workers {workers}: fill {fill_s:6.1f} s, setup {setup:5.1f} s, "
                      f"{per_it:6.3f} s/iteration, {default.steps} iterations -> {row['full_s']:6.1f} s", flush=True)
    print(json.dumps({"benchmark": "map", "checkpoint": args.checkpoint, "split": args.split, "fit_s": round(fit_s, 1),
                      "cpu": cpu_name(), "bf16": bf16, "cores": os.cpu_count(), "rows": rows}))


if __name__ == "__main__":
    main()
