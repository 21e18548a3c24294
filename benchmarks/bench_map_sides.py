"""`map` on a few takes: the two time directions side by side against the batches side by side.

    python benchmarks/bench_map_sides.py --data prepared/bandai --checkpoint mg-bandai2 [--steps 60]

With two threads (``workers=2``), `map` used to give each thread a batch of takes.  A job of a
few takes (a user's take with one to three gaps) then leaves a thread idle or gives it a batch
of one, and a small batch costs about what a large one does.  `map_optimise.directions_side_by_side`
scores each batch's forward and reversed terms side by side instead (two forked processes where
the OS forks, else two threads), below
`map_optimise.SIDES_MAX_TAKES` takes per thread.  This benchmark fills the same takes both ways
in one process (``SIDES_MAX_TAKES`` set to 0 for "batches"), with the checkpoint's chosen settings
from its carried start and `--steps` iterations, and prints the seconds, their ratio and the
largest difference of the two fills (cm).

Workloads: one 80-frame test window with a 1-s right-arm gap at frames 20-40 (the README's
example), the 15-s take of `bench_fill.py` (three 1-s gaps), and the first N test windows under
the paper protocol and under 1-s gaps (right arm, seed 2) for N in `--windows`.
The last line printed is JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from graphmoglow.data import load_prepared
from graphmoglow.gapflow_io import load_model
from graphmoglow.masks import protocol_mask
from graphmoglow.precision import add_precision_arguments, cpu_name, resolve_precision
from graphmoglow.reconstruction import map_optimise
from graphmoglow.reconstruction.map_config import chosen_map_config
from graphmoglow.reconstruction.map_optimise import map_impute
from graphmoglow.reconstruction.starts import baseline_from_carried, fill_start


def workloads(data, windows: list[int]) -> dict:
    """name -> (clips, hidden) of every workload."""
    skel = data.skeleton
    test = data.windows("test").astype(np.float32)
    arm = list(skel.groups["right_arm"])
    one = test[:1].copy()
    one_hidden = np.zeros((1, one.shape[1], skel.n_joints), dtype=bool)
    one_hidden[0, 20:40, arm] = True
    take = np.concatenate([test[i] for i in range(0, 8, 2)])[None, :300]
    take_hidden = np.zeros((1, 300, skel.n_joints), dtype=bool)
    for a0 in (40, 140, 240):
        take_hidden[0, a0 : a0 + 20, arm] = True
    out = {"one_window_1s_gap": (one, one_hidden), "take_15s_three_gaps": (take, take_hidden)}
    for n in windows:
        for kind in ("paper", "gap1"):
            hidden = protocol_mask("right_arm", skel, n, test.shape[1], 10, kind, data.fps, 2)
            out[f"{kind}_{n}_windows"] = (test[:n], hidden)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="mg-bandai2")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--windows", default="4,12,24")
    add_precision_arguments(p)
    a = p.parse_args()
    bf16 = resolve_precision(a.precision, "cpu") == "bf16"
    data = load_prepared(a.data)
    model, info = load_model(a.checkpoint)
    filler = baseline_from_carried(info["map_start"])
    cfg = chosen_map_config(model, info, workers=a.workers, bf16=bf16, steps=a.steps)
    metric = cfg.anchor_metric if cfg.uses_precision else None
    limit, rows = map_optimise.SIDES_MAX_TAKES, []
    for name, (clips, hidden) in workloads(data, [int(v) for v in a.windows.split(",") if v]).items():
        start, precision = fill_start(filler, clips, hidden, metric)
        fills, seconds = {}, {}
        for mode, value in (("batches", 0), ("sides", limit)):
            map_optimise.SIDES_MAX_TAKES = value
            t0 = time.perf_counter()
            fills[mode], _ = map_impute(model, clips, hidden, start, cfg, start_precision=precision)
            seconds[mode] = time.perf_counter() - t0
        map_optimise.SIDES_MAX_TAKES = limit
        diff = float(np.abs(fills["sides"] - fills["batches"]).max())
        row = {"workload": name, "takes": len(clips), "batches_s": round(seconds["batches"], 2),
               "sides_s": round(seconds["sides"], 2), "sides_over_batches": round(seconds["sides"] / seconds["batches"], 3),
               "max_diff_cm": diff, "side_by_side_by_default": map_optimise.directions_side_by_side(cfg, len(clips))}
        rows.append(row)
        print(f"{name:24s} batches {row['batches_s']:7.2f} s  sides {row['sides_s']:7.2f} s  "
              f"ratio {row['sides_over_batches']:.3f}  max diff {diff:.2e} cm", flush=True)
    print(json.dumps({"cpu": cpu_name(), "torch_threads": torch.get_num_threads(), "bf16": bf16, "steps": a.steps,
                      "workers": a.workers, "rows": rows}))


if __name__ == "__main__":
    main()
