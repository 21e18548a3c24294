"""Does the value of a gradient-free direction matter to `map`?  The paper protocol with the best
iterate chosen by the whole objective (what `map` does) against the ascended terms alone.

On the paper protocol every hidden entry lies in the forward take's first H frames, where under
the "local" objective it only conditions later frames: no gradient reaches it there, so Adam's
path is the same either way.  `map` still scores the forward take at every iterate, for its value
alone, and keeps each take's best iterate by the whole objective.  This study drops that value
(the best iterate by the reversed take and the priors only), to see what the score buys for
what it costs.  Shipped model, its chosen settings, validation windows, seed-1 masks, one batch
on this process's threads; printed: error (cm) and seconds of each, and the largest difference of
the two fills.

    OMP_NUM_THREADS=1 python experiments/best_iterate_value.py --data prepared/bandai --every 3 \
        --out docs/results/best_iterate_value_val_round15.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from guard_fire_rate import shipped  # noqa: E402
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import cpu_name  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute, map_objective  # noqa: E402

SCORED = map_objective.direction_log_prob


def _value_dropped(model, seq, kept, gradient_free, first_hidden, heads=None):
    """`direction_log_prob`, but a gradient-free direction counts 0 (its value is not scored)."""
    if gradient_free:
        return seq.new_zeros(seq.shape[0])
    return SCORED(model, seq, kept, gradient_free, first_hidden, heads)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", default="mg-bandai2")
    ap.add_argument("--joints", default="right_arm,left_leg,right_arm+left_leg,random4")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    w = data.windows("val").astype(np.float32)[:: a.every]
    model, start_filler, info = shipped(a.checkpoint)
    cfg = chosen_map_config(model, info, bf16=False, workers=1)  # fp32: the CPU-independent choice
    rows = []
    for joints in a.joints.split(","):
        hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, "paper", data.fps, 1)
        start, precision = fill_start(start_filler, w, hidden, cfg.anchor_metric if cfg.uses_precision else None)
        row, fills = {"joints": joints, "n": int(len(w)), "start_cm": float(_per_window(start, w, hidden).mean())}, {}
        for name, fn in (("scored", SCORED), ("dropped", _value_dropped)):
            map_objective.direction_log_prob = fn
            try:
                t0 = time.perf_counter()
                fills[name], _ = map_impute(model, w, hidden, start, cfg, start_precision=precision)
                row[f"{name}_s"] = round(time.perf_counter() - t0, 1)
            finally:
                map_objective.direction_log_prob = SCORED
            row[f"{name}_cm"] = float(_per_window(fills[name], w, hidden).mean())
        row["dropped_vs_scored"] = row["dropped_cm"] / row["scored_cm"]
        row["max_fill_difference_cm"] = float(np.abs(fills["scored"] - fills["dropped"]).max())
        rows.append(row)
        print(f"{joints:20s} start {row['start_cm']:.3f} | scored {row['scored_cm']:.3f} cm {row['scored_s']:6.1f} s"
              f" | dropped {row['dropped_cm']:.3f} cm {row['dropped_s']:6.1f} s ({row['dropped_vs_scored']:.3f}x)",
              flush=True)
    save_json(Path(a.out), {"command": " ".join(["python", *sys.argv]), "checkpoint": a.checkpoint,
                            "cpu": cpu_name(), "torch_threads": torch.get_num_threads(), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
