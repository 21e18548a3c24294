"""`map` with the MG's constant conditioning projected once (`nets.recurrent.SplitConditioning`)
against the whole conditioning at every iterate, in one process, at fp32 (where it is used).

    python benchmarks/bench_map_split.py --data prepared/bandai [--windows 44] [--kinds paper,gap1] [--steps 60]

For each setting (right arm hidden, test windows, seed-2 masks): `map` with the shipped MG's
chosen settings (at most --steps iterations), one batch on this process's torch threads, with
`map_objective.SPLIT_CONDITIONING` off and on, in turn, --repeats times; printed: seconds of
each, their ratio (on / off) and the largest difference of the two fills (cm).  Run it with
OMP_NUM_THREADS set; on an AVX2-only CPU, or to imitate one here, ONEDNN_MAX_CPU_ISA=AVX2
ATEN_CPU_CAPABILITY=avx2.  The last line is JSON.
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
from graphmoglow.precision import cpu_name
from graphmoglow.reconstruction import map_objective, reconstruct
from graphmoglow.reconstruction.map_config import chosen_map_config
from graphmoglow.reconstruction.starts import baseline_from_carried, fill_start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="mg-bandai2")
    p.add_argument("--windows", type=int, default=44)
    p.add_argument("--kinds", default="paper,gap1")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--repeats", type=int, default=2)
    a = p.parse_args()
    data = load_prepared(a.data)
    test = data.windows("test")[: a.windows].astype(np.float32)
    model, info = load_model(a.checkpoint)
    filler = baseline_from_carried(info["map_start"])
    cfg = chosen_map_config(model, info, bf16=False, steps=a.steps)
    rows = []
    for kind in a.kinds.split(","):
        hidden = protocol_mask("right_arm", data.skeleton, len(test), test.shape[1], 10, kind, data.fps, 2)
        start, precision = fill_start(filler, test, hidden, cfg.anchor_metric if cfg.uses_precision else None)
        times, fills = {False: [], True: []}, {}
        for _ in range(a.repeats):
            for on in (False, True):
                map_objective.SPLIT_CONDITIONING = on
                t0 = time.perf_counter()
                fills[on] = reconstruct(model, test, hidden, "map", start=start, map_config=cfg,
                                        start_precision=precision)
                times[on].append(time.perf_counter() - t0)
        diff = float(np.abs(fills[True] - fills[False]).max())
        off, on = min(times[False]), min(times[True])
        rows.append({"kind": kind, "off_s": round(off, 2), "on_s": round(on, 2), "ratio": round(on / off, 3),
                     "max_diff_cm": diff})
        print(f"{kind:8s} off {off:7.2f} s  on {on:7.2f} s  ratio {on / off:.3f}  max |diff| {diff:.2e} cm", flush=True)
    map_objective.SPLIT_CONDITIONING = True
    print(json.dumps({"cpu": cpu_name(), "torch_threads": torch.get_num_threads(), "windows": len(test),
                      "steps": a.steps, "rows": rows}))


if __name__ == "__main__":
    main()
