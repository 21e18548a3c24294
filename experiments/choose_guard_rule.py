"""Choose the typicality rule of `map`'s out-of-content guard on in-content validation windows.

Round 14: the round-10 rule (score frames observed with their whole history) leaves a take of
many short dropouts with nothing to judge by, and the guard then keeps the start.  For a shipped
model on the validation split, per setting: the joint Gaussian (the start, as the model's file
carries it), `map` unguarded (the model's chosen settings), and `map` guarded under each rule of
`guard.SCORED` -- each rule with its own reference (`guard.validation_reference`, as shipping
computes it) at `chosen.GUARD_QUANTILE` -- with how many windows each rule set back.  `map` runs
once per setting; the guards only read its per-window errors.  Out of content the rules are
compared by `guard_fire_rate.py` (forward passes only).

    python experiments/choose_guard_rule.py --data prepared/bandai --checkpoint mg-bandai2 \
        --every 3 --kinds random:0.02:10,gap0.5,gap1,paper --out docs/results/guard_rule_val_round14.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import JOINTS  # noqa: E402
from guard_fire_rate import shipped  # noqa: E402
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import resolve_precision  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402
from graphmoglow.reconstruction.chosen import GUARD_QUANTILE  # noqa: E402
from graphmoglow.reconstruction.guard import SCORED, guard_fires, typicality, validation_reference  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", default="mg-bandai2")
    ap.add_argument("--kinds", default="paper,gap0.5,gap1,random:0.02:10")
    ap.add_argument("--joints", default=",".join(JOINTS))
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2, help="map's workers")
    ap.add_argument("--seed", type=int, default=1, help="mask seed (1 = validation masks)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    w_all = data.windows("val").astype(np.float32)
    model, start_filler, info = shipped(a.checkpoint)
    references = {r: validation_reference(model, w_all, data.skeleton, data.fps, start_filler, r) for r in SCORED}
    cfg = chosen_map_config(model, info, bf16=(resolve_precision("auto", "cpu") == "bf16") or None, workers=a.workers)
    w = w_all[:: a.every]
    rows = []
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, a.seed)
            t0 = time.perf_counter()
            start, precision = fill_start(start_filler, w, hidden, cfg.anchor_metric if cfg.uses_precision else None)
            filled, _ = map_impute(model, w, hidden, start, cfg, start_precision=precision)
            jg, mp = _per_window(start, w, hidden), _per_window(filled, w, hidden)
            row = {"kind": kind, "joints": joints, "n": int(len(w)), "jg_cm": float(jg.mean()), "map_cm": float(mp.mean()),
                   "wall_s": round(time.perf_counter() - t0, 1)}
            for rule in SCORED:
                tau = typicality(model, start, hidden, scored=rule)
                fires = guard_fires(tau, references[rule], GUARD_QUANTILE)
                row[rule] = {"guarded_cm": float(np.where(fires, jg, mp).mean()), "fired": int(fires.sum()),
                             "unjudged": int(np.isnan(tau).sum())}
            rows.append(row)
            print(f"{kind:15s} {joints:20s} JG {row['jg_cm']:.3f} map {row['map_cm']:.3f} | "
                  + " | ".join(f"{r}: {row[r]['guarded_cm']:.3f} fired {row[r]['fired']}" for r in SCORED)
                  + f" ({row['wall_s']:.0f} s)", flush=True)
            save_json(Path(a.out), {"command": " ".join(["python", *sys.argv]), "checkpoint": a.checkpoint,
                                    "quantile": GUARD_QUANTILE, "references": references, "rows": rows})
    print("| setting | JG cm | map unguarded / JG | " + " | ".join(f"guarded ({r}) / JG, fired" for r in SCORED)
          + " |\n|---|---|---|" + "---|" * len(SCORED))
    for r in rows:
        print(f"| {r['kind']}, {r['joints']} | {r['jg_cm']:.3f} | {r['map_cm'] / r['jg_cm']:.3f} | "
              + " | ".join(f"{r[k]['guarded_cm'] / r['jg_cm']:.3f}, {r[k]['fired']}" for k in SCORED) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
