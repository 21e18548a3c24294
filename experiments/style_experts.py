"""Round 25: `map` with a style expert per take, the style the mixture picks -- no oracle.

Round 24 bounded a style-aware MG by style experts told the true style (docs/log/round-24.md).
Here every take is filled the way a shipped feature would fill it: the style mixture (the shipped
MG's carried start) picks a component per take; component 0 (no style clearly more likely) keeps
the shipped MG, component k uses the MG fine-tuned on that style's training clips
(`style_finetune.py train`).  `map` runs with the shipped MG's chosen settings (mirror average at
the edges included) and is guarded as `reconstruct`'s default is (the shipped MG's guard).  Per
setting: the start's error, the shipped MG's fill and the experts' fill (cm), bone RMSE and skate
of the experts' fill, and how many takes each component took.  ``--shift K`` fills each take with
a wrong style's expert on purpose (what a wrong pick costs, as on motion of a style it never saw).

    OMP_NUM_THREADS=1 python experiments/style_experts.py --out OUT.json \
        --experts active=out/r24/ft_active/best.pt,normal=out/r25/ft_normal/best.pt,... \
        --kinds paper,gap0.25,gap0.5,gap1 --every 3
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import JOINTS, score  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.checkpoint import load_checkpoint  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import cpu_name, resolve_precision  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402
from graphmoglow.reconstruction.guard import guard_map_fill  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried  # noqa: E402

SHIPPED = "models/mg-bandai2.pt"


def fill_by_style(model, states: dict, shipped: dict, groups: list[str], start_filler, truth, hidden, cfg, metric,
                  shift: int = 0):
    """`map`'s fill of every take with the weights of the component the mixture picks for it
    (`states[style]`, or the shipped weights for component 0 and styles without an expert); the
    picks (N,).  `shift` > 0: a wrong expert on purpose, the style `shift` places further in the
    mixture's list (how much a wrong pick costs)."""
    pick = start_filler.choose_components(truth, hidden)
    out = np.empty_like(truth)
    for k in np.unique(pick):
        rows = np.flatnonzero(pick == k)
        style = groups[(k - 1 + shift) % len(groups)] if k > 0 else None
        model.load_state_dict(states.get(style, shipped))
        model.eval()
        start, prec = fill_start(start_filler, truth[rows], hidden[rows], metric)
        out[rows], _ = map_impute(model, truth[rows], hidden[rows], start, cfg, start_precision=prec)
    model.load_state_dict(shipped)
    model.eval()
    return out, pick


def shipped_on(data_dir: str, split: str, every: int):
    """The prepared data, every `every`-th window of `split` (float32), the shipped MG at the precision
    `auto` picks here, its info, and whether that is bf16."""
    data = load_prepared(data_dir)
    truth = data.windows(split)[::every].astype(np.float32)
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    model, info = load_checkpoint(SHIPPED)
    model.set_bf16(bf16)
    return data, truth, model, info, bf16


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="prepared/bandai")
    ap.add_argument("--split", default="val")
    ap.add_argument("--out", required=True)
    ap.add_argument("--experts", required=True, help="STYLE=CHECKPOINT,... (a style of the mixture's groups)")
    ap.add_argument("--kinds", default="paper,gap0.25,gap0.5,gap1")
    ap.add_argument("--joints", default=",".join(JOINTS))
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1, help="mask seed (1: validation's, 2: the test table's)")
    ap.add_argument("--shift", type=int, default=0, help="fill with the expert this many styles further (a wrong pick)")
    a = ap.parse_args()

    data, truth, model, info, bf16 = shipped_on(a.data, a.split, a.every)
    shipped = {k: v.clone() for k, v in model.state_dict().items()}
    start_filler = baseline_from_carried(info["map_start"])
    groups = list(start_filler.groups)
    experts = dict(item.split("=", 1) for item in a.experts.split(","))
    unknown = sorted(set(experts) - set(groups))
    if unknown:
        ap.error(f"--experts: {', '.join(unknown)} not among the mixture's styles ({', '.join(groups)})")
    states = {s: torch.load(p, map_location="cpu", weights_only=False)["model"] for s, p in experts.items()}
    cfg = chosen_map_config(model, info, bf16=bf16 or None, workers=1)
    metric = cfg.anchor_metric if cfg.uses_precision else None
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "precision": "bf16" if bf16 else "fp32",
              "split": a.split, "every": a.every, "seed": a.seed, "windows": int(len(truth)), "experts": experts,
              "groups": groups, "shift": a.shift, "torch_threads": torch.get_num_threads(), "rows": []}
    skel, fps = data.skeleton, data.fps
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, skel, len(truth), truth.shape[1], model.history, kind, fps, a.seed)
            row: dict = {"kind": kind, "joints": joints}
            start, prec = fill_start(start_filler, truth, hidden, metric)
            row["start_cm"] = score(start, truth, hidden, skel, fps)["error_cm"]
            t0 = time.perf_counter()
            filled, _ = map_impute(model, truth, hidden, start, cfg, start_precision=prec)
            filled, guard = guard_map_fill(model, info, cfg, hidden, filled, start)
            row["shipped"] = {**score(filled, truth, hidden, skel, fps), "guard_fired": guard.get("fired"),
                              "wall_s": round(time.perf_counter() - t0, 1)}
            t0 = time.perf_counter()
            filled, pick = fill_by_style(model, states, shipped, groups, start_filler, truth, hidden, cfg, metric,
                                         a.shift)
            filled, guard = guard_map_fill(model, info, cfg, hidden, filled, start)
            row["experts"] = {**score(filled, truth, hidden, skel, fps), "guard_fired": guard.get("fired"),
                              "wall_s": round(time.perf_counter() - t0, 1)}
            row["picks"] = {("every clip" if k == 0 else groups[k - 1]): int((pick == k).sum()) for k in np.unique(pick)}
            row["ratio"] = row["experts"]["error_cm"] / row["shipped"]["error_cm"]
            result["rows"].append(row)
            print(json.dumps({"kind": kind, "joints": joints, "start": row["start_cm"],
                              "shipped": row["shipped"]["error_cm"], "experts": row["experts"]["error_cm"],
                              "ratio": round(row["ratio"], 4), "picks": row["picks"]}), flush=True)
            save_json(Path(a.out), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
