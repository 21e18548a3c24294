"""Is `map`'s error the density's or the optimiser's?  The flow's log-likelihood of the truth
against that of `map`'s fill and of its start, on validation windows.

Per setting (shipped model, its chosen `map` settings, validation windows, seed-1 masks): the
take's whole log-likelihood under the flow, forward plus time-reversed (every frame from H on,
`features.reverse`), for the truth, the joint Gaussian's fill (the start) and `map`'s fill
(unguarded); printed as the mean difference to the truth per window and per hidden coordinate,
and how often each fill is more likely than the truth.  If the fill is more likely than the
truth, a better optimiser cannot move the fill towards it: the density's own mode is elsewhere.
For a Gaussian posterior, a draw (the truth, if the model is right) lies 0.5 nats per coordinate
below the mode on average.

    python experiments/density_limit.py --data prepared/bandai --every 3 \
        --out docs/results/density_limit_val_round14.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from guard_fire_rate import shipped  # noqa: E402
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.features import reverse  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import resolve_precision  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402


def log_likelihood(model, clips: np.ndarray) -> np.ndarray:
    """(N,) nats: the flow's log-likelihood of each take forward plus of the take reversed."""
    with torch.no_grad():
        fwd = model.log_prob(torch.as_tensor(clips)).double().sum(1)
        back = model.log_prob(torch.as_tensor(np.ascontiguousarray(reverse(clips)))).double().sum(1)
    return (fwd + back).numpy()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", default="mg-bandai2")
    ap.add_argument("--kinds", default="paper,gap1")
    ap.add_argument("--joints", default="right_arm,left_leg")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    w = data.windows("val").astype(np.float32)[:: a.every]
    model, start_filler, info = shipped(a.checkpoint)
    cfg = chosen_map_config(model, info, bf16=(resolve_precision("auto", "cpu") == "bf16") or None, workers=1)
    truth_ll = log_likelihood(model, w)
    rows = []
    for joints in a.joints.split(","):
        for kind in a.kinds.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
            start, precision = fill_start(start_filler, w, hidden, cfg.anchor_metric if cfg.uses_precision else None)
            filled, _ = map_impute(model, w, hidden, start, cfg, start_precision=precision)
            coords = 3 * hidden.sum(axis=(1, 2))
            row = {"kind": kind, "joints": joints, "n": int(len(w)), "hidden_coords_mean": float(coords.mean())}
            for name, fill in (("start", start), ("map", filled)):
                gain = log_likelihood(model, fill) - truth_ll
                row[name] = {"error_cm": float(_per_window(fill, w, hidden).mean()),
                             "ll_minus_truth_nats": float(gain.mean()),
                             "per_hidden_coord": float((gain / coords).mean()),
                             "more_likely_than_truth": float((gain > 0).mean())}
            rows.append(row)
            print(f"{joints:10s} {kind:6s} " + " | ".join(
                f"{k}: {row[k]['error_cm']:.3f} cm, LL - truth {row[k]['ll_minus_truth_nats']:+.1f} nats "
                f"({row[k]['per_hidden_coord']:+.2f} per coord), above truth {100 * row[k]['more_likely_than_truth']:.0f} %"
                for k in ("start", "map")), flush=True)
    save_json(Path(a.out), {"command": " ".join(["python", *sys.argv]), "checkpoint": a.checkpoint, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
