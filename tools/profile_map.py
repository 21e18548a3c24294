"""Where `map`'s time goes: `torch.profiler` over one batch of test windows, the operators by
their own CPU time.

    OMP_NUM_THREADS=1 python tools/profile_map.py --data prepared/bandai [--windows 44] [--kind paper] [--steps 20] [--round13]

The shipped MG's chosen settings at --steps iterations, right arm hidden (`masks.protocol_mask`,
seed 2), at the precision `reconstruct` would pick; one untimed warm-up run, then the profiled
one.  To see an AVX2-only CPU's path here, cap the kernels: ONEDNN_MAX_CPU_ISA=AVX2
ATEN_CPU_CAPABILITY=avx2.  A developer's look, not a benchmark: compare runs as shares.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from torch.profiler import ProfilerActivity, profile

from graphmoglow.checkpoint import load_checkpoint
from graphmoglow.data import load_prepared
from graphmoglow.masks import protocol_mask
from graphmoglow.precision import cpu_name, resolve_precision
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_objective, reconstruct
from graphmoglow.reconstruction.starts import baseline_from_carried


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="mg-bandai2")
    p.add_argument("--windows", type=int, default=44)
    p.add_argument("--kind", default="paper")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--rows", type=int, default=25)
    p.add_argument("--round13", action="store_true",
                   help="a gradient-free direction with its whole conditioning at every iterate (round 13's path)")
    a = p.parse_args()
    map_objective.SPLIT_GRADIENT_FREE = not a.round13
    data = load_prepared(a.data)
    test = data.windows("test")[: a.windows].astype(np.float32)
    model, info = load_checkpoint(a.checkpoint)
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    cfg = chosen_map_config(model, info, bf16=bf16 or None, steps=a.steps)
    hidden = protocol_mask("right_arm", data.skeleton, len(test), test.shape[1], model.history, a.kind, data.fps, 2)
    start, precision = fill_start(baseline_from_carried(info["map_start"]), test, hidden,
                                  cfg.anchor_metric if cfg.uses_precision else None)

    def run() -> float:
        t0 = time.perf_counter()
        reconstruct(model, test, hidden, "map", start=start, map_config=cfg, start_precision=precision)
        return time.perf_counter() - t0

    warm = run()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        profiled = run()
    print(f"{cpu_name()}, {'bf16' if bf16 else 'fp32'}: warm-up {warm:.2f} s, profiled run {profiled:.2f} s")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=a.rows))


if __name__ == "__main__":
    main()
