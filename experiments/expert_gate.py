"""Round 26: gate the style experts by the take's own likelihood -- does it stop a wrong pick?

Round 25 shipped one fine-tuned MG per style (`reconstruction/experts.py`); the carried style
mixture picks the style of a take, and a wrong pick cost 1.21-1.25 x the shipped MG (validation,
0.5-s gaps).  The gate tried here: a take is filled by its picked style's expert only where that
expert finds the take's observed motion more likely than the shipped MG does (`guard.typicality`
of the start, nats per pose coordinate; the expert's exceeds the model's by more than a margin).
The gate reads the observed frames only, so it is judged before any fill.

Per setting, for every take: the start, the shipped MG's `map` fill, the fill by the picked
style's expert (the right pick, as shipped) and by the next style's (`--shift`, a wrong pick),
and each take's typicality under the model and each expert.  The fills go to ``--fills DIR``
(npz, outside git); the JSON holds, per margin, the gated fill's error for the right and the
wrong pick (guarded as `reconstruct`'s default is), and how many takes the gate let through.

    OMP_NUM_THREADS=1 python experiments/expert_gate.py --kinds gap0.5 --out OUT.json --fills out/r26/fills
    python experiments/expert_gate.py --analyse OUT.json --fills out/r26/fills   # other margins, no refill
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import JOINTS, score  # noqa: E402
from style_experts import shipped_on  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import cpu_name  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, map_impute, reconstruct  # noqa: E402
from graphmoglow.reconstruction.experts import experts_of, interior_styles, picked_styles  # noqa: E402
from graphmoglow.reconstruction.guard import guard_map_fill, typicality  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried, fill_start  # noqa: E402

MARGINS = (-np.inf, -0.02, -0.01, 0.0, 0.01, 0.02, 0.05, np.inf)  # -inf: ungated (round 25); inf: no experts


def shifted(styles: list, groups: list[str], shift: int) -> list:
    """Each picked style replaced by the one `shift` places further in the mixture's list."""
    return [None if s is None else groups[(groups.index(s) + shift) % len(groups)] for s in styles]


def gated(expert_fill: np.ndarray, shipped_fill: np.ndarray, tau_expert: np.ndarray, tau_model: np.ndarray,
          used: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The expert's fill where the take went to an expert (`used`) and the gate lets it through."""
    through = used & (np.nan_to_num(tau_expert - tau_model, nan=-np.inf) > margin)
    return np.where(through[:, None, None], expert_fill, shipped_fill), through


def cell_rows(meta: dict, cell: dict, arrays: dict, model, info, cfg, truth, skel, fps) -> list[dict]:
    """The gated errors of one setting, every margin, right and wrong pick."""
    hidden, start = arrays["hidden"], arrays["start"]
    out = []
    for margin in MARGINS:
        row = {"margin": None if not np.isfinite(margin) else margin,
               "gate": "none (round 25)" if margin == -np.inf else ("no experts" if margin == np.inf else "typicality")}
        for pick in ("right", "wrong"):
            used = arrays[f"used_{pick}"]
            fill, through = gated(arrays[f"fill_{pick}"], arrays["fill_shipped"], arrays[f"tau_{pick}"],
                                  arrays["tau_model"], used, margin)
            fill, guard = guard_map_fill(model, info, cfg, hidden, fill, start)
            row[pick] = {**score(fill, truth, hidden, skel, fps), "through": int(through.sum()),
                         "expert_takes": int(used.sum()), "guard_fired": guard.get("fired")}
            row[pick]["ratio_to_shipped"] = row[pick]["error_cm"] / cell["shipped_cm"]
        out.append(row)
    return out


def fill_cell(model, info, cfg, experts, start_filler, groups, truth, hidden, shift: int) -> tuple[dict, dict]:
    """Every fill and typicality of one setting (the arrays) and its timings."""
    metric = cfg.anchor_metric if cfg.uses_precision else None
    start, prec = fill_start(start_filler, truth, hidden, metric)
    styles = interior_styles(picked_styles(start_filler), hidden)
    arrays = {"hidden": hidden, "start": start}
    times = {}
    t0 = time.perf_counter()
    arrays["fill_shipped"], _ = map_impute(model, truth, hidden, start, cfg, start_precision=prec)
    times["shipped_s"] = round(time.perf_counter() - t0, 1)
    arrays["tau_model"] = typicality(model, start, hidden)
    for pick, these in (("right", styles), ("wrong", shifted(styles, groups, shift))):
        t0 = time.perf_counter()
        arrays[f"fill_{pick}"] = reconstruct(model, truth, hidden, "map", start=start, map_config=cfg,
                                             start_precision=prec, experts=experts, styles=these)
        times[f"{pick}_s"] = round(time.perf_counter() - t0, 1)
        used = np.array([s in experts.styles for s in these])
        tau = np.full(len(truth), np.nan)
        for style in set(s for s in these if s in experts.styles):
            rows = np.flatnonzero([s == style for s in these])
            tau[rows] = typicality(experts.flow(style), start[rows], hidden[rows])
        arrays[f"used_{pick}"], arrays[f"tau_{pick}"] = used, tau
        arrays[f"style_{pick}"] = np.array([s or "" for s in these])
    return arrays, times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="prepared/bandai")
    ap.add_argument("--split", default="val")
    ap.add_argument("--out", help="the JSON to write")
    ap.add_argument("--fills", required=True, help="folder of the per-setting npz files (outside git)")
    ap.add_argument("--analyse", help="recompute the gated rows of this JSON from its saved fills")
    ap.add_argument("--kinds", default="gap0.5,gap1")
    ap.add_argument("--joints", default=",".join(JOINTS))
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1, help="mask seed (1: validation's, 2: the test table's)")
    ap.add_argument("--shift", type=int, default=1, help="the wrong pick: the style this many places further")
    a = ap.parse_args()

    data, truth, model, info, bf16 = shipped_on(a.data, a.split, a.every)
    experts = experts_of(model, info)
    start_filler = baseline_from_carried(info["map_start"])
    groups = list(start_filler.groups)
    cfg = chosen_map_config(model, info, bf16=bf16 or None, workers=1)
    fills = Path(a.fills)
    fills.mkdir(parents=True, exist_ok=True)
    skel, fps = data.skeleton, data.fps
    if a.analyse:
        result = json.loads(Path(a.analyse).read_text())
        for cell in result["cells"]:
            arrays = dict(np.load(fills / cell["fills"]))
            cell["rows"] = cell_rows(result, cell, arrays, model, info, cfg, truth, skel, fps)
        save_json(Path(a.out or a.analyse), result)
        return 0
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "precision": "bf16" if bf16 else "fp32",
              "split": a.split, "every": a.every, "seed": a.seed, "windows": int(len(truth)), "shift": a.shift,
              "groups": groups, "margins_nats_per_coordinate": [m if np.isfinite(m) else str(m) for m in MARGINS],
              "cells": []}
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, skel, len(truth), truth.shape[1], model.history, kind, fps, a.seed)
            arrays, times = fill_cell(model, info, cfg, experts, start_filler, groups, truth, hidden, a.shift)
            name = f"{a.split}_{kind}_{joints}_s{a.seed}.npz"
            np.savez_compressed(fills / name, **arrays)
            shipped, _ = guard_map_fill(model, info, cfg, hidden, arrays["fill_shipped"], arrays["start"])
            cell = {"kind": kind, "joints": joints, "fills": name, **times,
                    "start_cm": score(arrays["start"], truth, hidden, skel, fps)["error_cm"],
                    "shipped_cm": score(shipped, truth, hidden, skel, fps)["error_cm"]}
            cell["rows"] = cell_rows(result, cell, arrays, model, info, cfg, truth, skel, fps)
            result["cells"].append(cell)
            print(json.dumps({"kind": kind, "joints": joints, "shipped": cell["shipped_cm"],
                              **{f"{r['gate']}@{r['margin']}": [round(r[p]["ratio_to_shipped"], 3) for p in ("right", "wrong")]
                                 for r in cell["rows"]}}), flush=True)
            save_json(Path(a.out), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
