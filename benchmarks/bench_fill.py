"""Fill speed on a take and on a split: the GapFlow (``gap``) beside the joint Gaussian and ``map``.

    python benchmarks/bench_fill.py --data prepared/bandai --map mg-bandai2 [--gapflow out/gap/main/best.pt]

Two workloads, the ones issue 21 names: (1) one 15-s take (300 frames at 20 fps, consecutive test
windows joined) with three 1-s gaps of the right arm (frames 40-60, 140-160, 240-260); (2) the
test split's windows, paper protocol, right arm (`masks.protocol_mask`, seed 2).  Each method
fills both in this process, on the same inputs, with the threads torch has (set OMP_NUM_THREADS);
compare them as ratios.  ``map`` runs with its checkpoint's chosen settings from the start the
checkpoint carries (`--map-workers` side by side), at the precision `reconstruct` would choose
(``--precision auto``: bf16 where the CPU runs it natively, else fp32); ``--map none`` leaves it
out (minutes); ``--unmirrored`` also times it without its mirror average (`MapConfig.mirror`,
round 17's default); ``--unsplit`` also times it with the MG's whole conditioning recomputed at every
iterate (`nets.recurrent.SplitConditioning` off: round 12's path); ``--round13`` with it off only in
a direction scored for its value alone (round 13's path).  ``--gapflow`` adds a GapFlow
checkpoint (none by default: none is shipped).
Printed: seconds and hidden-marker error per method and workload; the last line is JSON.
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
from graphmoglow.metrics.errors import hidden_marker_error
from graphmoglow.precision import add_precision_arguments, cpu_name, resolve_precision
from graphmoglow.reconstruction import map_objective, reconstruct
from graphmoglow.reconstruction.density import density_for
from graphmoglow.reconstruction.map_config import chosen_map_config
from graphmoglow.reconstruction.starts import baseline_from_carried, fill_start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--gapflow", default="none", help="a GapFlow checkpoint, or none")
    p.add_argument("--map", default="mg-bandai2", help="an MG/STMG checkpoint carrying its start, or none")
    p.add_argument("--map-workers", type=int, default=2)
    p.add_argument("--expert", default="", metavar="CKPT@W",
                   help="also time map with CKPT's flow in its density at weight W (--map-set expert / expert_weight)")
    p.add_argument("--windows", type=int, default=0, help="use only the first N test windows (0 = all)")
    add_precision_arguments(p)
    p.add_argument("--map-batches", default="", help="comma-separated MapConfig.batch_size values to time "
                                                     "beside the default (map only)")
    p.add_argument("--unsplit", action="store_true",
                   help="also time map with the whole conditioning at every iterate (map_objective.SPLIT_CONDITIONING off)")
    p.add_argument("--round13", action="store_true",
                   help="also time map with a gradient-free direction's whole conditioning at every iterate "
                        "(map_objective.SPLIT_GRADIENT_FREE off: round 13's path)")
    p.add_argument("--unmirrored", action="store_true",
                   help="also time map without its mirror average (--map-set mirror=off: round 17's default)")
    p.add_argument("--both-precisions", action="store_true",
                   help="where bf16 is chosen, time map in fp32 too (which precision suits map on this CPU)")
    a = p.parse_args()
    numeric = resolve_precision(a.precision, "cpu")
    data = load_prepared(a.data)
    skel = data.skeleton
    test = data.windows("test").astype(np.float32)
    if a.windows:
        test = test[: a.windows]
    take = np.concatenate([test[i] for i in range(0, 8, 2)])[None, :300]  # 4 x 80 frames, cut to 300
    take_hidden = np.zeros((1, take.shape[1], skel.n_joints), dtype=bool)
    arm = list(skel.groups["right_arm"])
    for a0 in (40, 140, 240):
        take_hidden[0, a0 : a0 + 20, arm] = True
    split_hidden = protocol_mask("right_arm", skel, len(test), test.shape[1], 10, "paper", data.fps, 2)
    workloads = {"take_15s": (take, take_hidden), f"test_{len(test)}_windows": (test, split_hidden)}
    methods = {}
    if a.gapflow != "none":
        gap, _ = load_model(a.gapflow)
        methods["gap"] = lambda x, h: reconstruct(gap, x, h, "gap", seed=0)
    if a.map != "none":
        mg, info = load_model(a.map)
        filler = baseline_from_carried(info["map_start"])
        methods["joint_gaussian"] = lambda x, h: filler.fill(x, h)

        def run_map(x, h, bf16, batch=None, **sets):
            cfg = chosen_map_config(mg, info, workers=a.map_workers, bf16=bf16, batch_size=batch, **sets)
            metric = cfg.anchor_metric if cfg.uses_precision else None
            start, precision = fill_start(filler, x, h, metric)
            return reconstruct(mg, x, h, "map", start=start, map_config=cfg, start_precision=precision,
                               density=density_for(mg, cfg))  # an expert is loaded inside the timing

        methods["map"] = lambda x, h: run_map(x, h, numeric == "bf16")
        if a.both_precisions and numeric == "bf16":  # the other precision too, in the same process
            methods["map fp32"] = lambda x, h: run_map(x, h, False)
        def switched_off(flag):  # map with one of map_objective's switches off, back on afterwards
            def run(x, h):
                setattr(map_objective, flag, False)
                try:
                    return run_map(x, h, numeric == "bf16")
                finally:
                    setattr(map_objective, flag, True)
            return run

        if a.unsplit:
            methods["map unsplit"] = switched_off("SPLIT_CONDITIONING")
        if a.round13:
            methods["map round13"] = switched_off("SPLIT_GRADIENT_FREE")
        if a.unmirrored:
            methods["map unmirrored"] = lambda x, h: run_map(x, h, numeric == "bf16", mirror="off")
        if a.expert:
            ckpt, _, w = a.expert.rpartition("@")
            methods["map + expert"] = lambda x, h: run_map(x, h, numeric == "bf16", expert=ckpt, expert_weight=float(w))
        for size in (int(v) for v in a.map_batches.split(",") if v):
            methods[f"map batch {size}"] = lambda x, h, size=size: run_map(x, h, numeric == "bf16", size)
    rows = []
    for wl, (x, h) in workloads.items():
        for name, fill in methods.items():
            t0 = time.perf_counter()
            out = fill(x, h)
            s = time.perf_counter() - t0
            err = hidden_marker_error(out, x, h, skel)["mean_cm"]
            rows.append({"workload": wl, "method": name, "seconds": round(s, 2), "error_cm": round(err, 4)})
            print(f"{wl:22s} {name:15s} {s:8.2f} s  error {err:.3f} cm", flush=True)
    print(json.dumps({"cpu": cpu_name(), "torch_threads": torch.get_num_threads(), "precision": numeric,
                      "map_workers": a.map_workers, "rows": rows}))


if __name__ == "__main__":
    main()
