"""Round 27: test-time adaptation -- fine-tune the flow on the take's own observed frames, then `map`.

Round 24 measured that an MG fine-tuned on the very validation clips fills their arm 20 % better
(an in-sample bound that saw the gaps' truth).  A user's take carries part of that information
without any truth: its observed frames are the same person, style and gait as its gaps.  Here
each take gets its own copy of the flow, trained for STEPS Adam steps (lr LR) on the take as
its start fills it, scoring only the frames with nothing hidden (`guard.typicality`'s
"observed" frames; the filled ones reach them only through the history), in both time
directions (`features.reverse`) and, with ``--mirror``, their mirror images; then `map` (the
shipped MG's chosen settings, its carried start, unguarded, no style experts) fills the take
with that copy.  ``STEPS=0`` is the same path with the shipped weights: the control.

``--screen`` replaces `map` by a cheap probe: the adapted copy's NLL of the *true* take's frames
that hold a hidden entry (nats per pose coordinate, both directions, the truth's own history).
An adaptation that makes the truth of the gap less likely cannot make `map`'s fill better.

    OMP_NUM_THREADS=1 python experiments/take_adapt.py --kinds gap1 --screen \
        --variants 0:0,10:1e-4,30:1e-4,30:3e-5,100:3e-5,30:1e-5,10:1e-3:actnorm,30:1e-3:actnorm,30:1e-2:actnorm,\
10:1e-4:head,30:1e-4:head,10:1e-3:invconv --out docs/results/take_adapt_screen_val_round27.json
    OMP_NUM_THREADS=1 python experiments/take_adapt.py --kinds gap1 --variants 0:0,30:1e-4 --limit 3 --out OUT.json
    OMP_NUM_THREADS=1 python experiments/take_adapt.py --kinds gap0.5 --variants 0:0,30:1e-3:actnorm --out OUT.json

A variant is STEPS:LR[:PARAMS] (PARAMS one of `PARAM_SETS`, default all).

Validation split only (every 3rd window, seed-1 masks, as rounds 24-26).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import _per_window  # noqa: E402

import graphmoglow.data as data_module  # noqa: E402
from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.checkpoint import load_checkpoint  # noqa: E402
from graphmoglow.features import mirror, reverse  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import cpu_name  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried  # noqa: E402

SHIPPED = "models/mg-bandai2.pt"


def adaptation_takes(take: np.ndarray, hidden: np.ndarray, skeleton, use_mirror: bool) -> tuple[np.ndarray, np.ndarray]:
    """The take (T, D) filled by its start, in both time directions (and mirrored): (K, T, D) and
    the (K, T) frames with nothing hidden."""
    seen = ~hidden.any(axis=-1)
    takes, masks = [take, reverse(take)], [seen, seen[::-1]]
    if use_mirror:
        takes += [mirror(t, skeleton) for t in takes]
        masks += masks
    return np.stack(takes).astype(np.float32), np.stack(masks)


#: the parameter sets an adaptation may train: names containing one of the parts ("" = every one)
PARAM_SETS = {"all": ("",), "actnorm": ("actnorm",), "head": ("actnorm", "net.out"), "invconv": ("actnorm", "invconv")}


def adapt(model, takes: np.ndarray, seen: np.ndarray, steps: int, lr: float, params: str = "all"):
    """A copy of `model` after `steps` Adam steps on the mean NLL of the `seen` frames t >= H,
    training the parameters `PARAM_SETS[params]` names."""
    flow = copy.deepcopy(model)
    if steps == 0:
        return flow
    flow.set_bf16(False)
    flow.eval()
    x = torch.as_tensor(takes)
    w = torch.as_tensor(seen[:, model.history:], dtype=torch.float32)
    parts = PARAM_SETS[params]
    trained = [p for n, p in flow.named_parameters() if any(part in n for part in parts)]
    opt = torch.optim.Adam(trained, lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        loss = -(flow.log_prob(x) * w).sum() / w.sum().clamp(min=1) / flow.pose_dim
        loss.backward()
        opt.step()
    flow.eval()
    return flow


def truth_gap_nll(flow, truth: np.ndarray, hidden: np.ndarray) -> float:
    """The NLL (nats per pose coordinate) `flow` gives the true take's frames t >= H that hold a
    hidden entry, forward and time-reversed, each frame conditioned on the truth's history."""
    h = flow.history
    gap = hidden.any(axis=-1)
    xs = np.stack([truth, reverse(truth)]).astype(np.float32)
    scored = np.stack([gap, gap[::-1]])[:, h:]
    flow.set_bf16(False)
    with torch.no_grad():
        logp = flow.log_prob(torch.as_tensor(xs)).double().numpy()
    return float(-(logp * scored).sum() / max(1, scored.sum()) / flow.pose_dim)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="prepared/bandai")
    ap.add_argument("--kinds", default="gap0.5,gap1")
    ap.add_argument("--joints", default="right_arm")
    ap.add_argument("--variants", default="0:0,30:1e-4", help="STEPS:LR,... (0:0 = the shipped weights)")
    ap.add_argument("--mirror", action="store_true", help="adapt on the mirror images too")
    ap.add_argument("--screen", action="store_true", help="score the truth of the gaps instead of running map")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--limit", type=int, default=0, help="first N windows only (0: all)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()

    data = data_module.load_prepared(a.data)
    w = data.windows("val").astype(np.float32)[:: a.every]
    if a.limit:
        w = w[: a.limit]
    model, info = load_checkpoint(SHIPPED)
    model.eval()
    cfg = chosen_map_config(model, info, bf16=None, workers=1)
    metric = cfg.anchor_metric if cfg.uses_precision else None
    start_filler = baseline_from_carried(info["map_start"])
    variants = [(int(v[0]), float(v[1]), v[2] if len(v) > 2 else "all") for v in (x.split(":") for x in a.variants.split(","))]
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "split": "val", "every": a.every,
              "windows": int(len(w)), "mirror": a.mirror, "screen": a.screen, "rows": []}
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
            start, prec = fill_start(start_filler, w, hidden, metric)
            row = {"kind": kind, "joints": joints, "start_cm": float(_per_window(start, w, hidden).mean())}
            for steps, lr, params in variants:
                name = f"{steps}:{lr:g}:{params}"
                errs, t_adapt, t_map = [], 0.0, 0.0
                for i in range(len(w)):
                    t0 = time.perf_counter()
                    takes, seen = adaptation_takes(start[i], hidden[i], data.skeleton, a.mirror)
                    flow = adapt(model, takes, seen, steps, lr, params)
                    t1 = time.perf_counter()
                    if a.screen:
                        errs.append(truth_gap_nll(flow, w[i], hidden[i]))
                        t_adapt += t1 - t0
                        continue
                    filled, _ = map_impute(flow, w[i : i + 1], hidden[i : i + 1], start[i : i + 1], cfg,
                                           start_precision=prec.takes(np.array([i])))
                    t_map += time.perf_counter() - t1
                    t_adapt += t1 - t0
                    errs.append(float(_per_window(filled, w[i : i + 1], hidden[i : i + 1])[0]))
                row[name] = float(np.mean(errs))
                row[f"{name}_per_window"] = [round(e, 4) for e in errs]
                row[f"{name}_adapt_s"], row[f"{name}_map_s"] = round(t_adapt, 1), round(t_map, 1)
                print(json.dumps({k: v for k, v in row.items() if not k.endswith("per_window")}), flush=True)
                save_json(Path(a.out), result | {"rows": result["rows"] + [row]})
            result["rows"].append(row)
            save_json(Path(a.out), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
