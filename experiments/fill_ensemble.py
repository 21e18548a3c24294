"""Is an average of `map` fills better than one?  Members: models, and the mirrored take.

A fill's error has a part that depends on the model (its weights, its seed, its architecture)
and on which side of the body it sees the gap on (MG is trained on mirrored clips, but is not
mirror-symmetric).  Averaging the `map` fills of several members cancels some of that part.
A member is ``NAME=CHECKPOINT[:mirror][:KEY=VALUE...]`` (``mirror``: the take mirrored,
filled from the mirrored joint-Gaussian start, mirrored back; ``KEY=VALUE``: a `map` setting,
e.g. ``steps=125``).  Each member fills
every --every-th window of --split (seed-1 masks, the model's chosen settings, unguarded, the
carried start of --start-from); the fills are cached in --cache, then every --combo (a
``+``-joined list of member names) is scored.  The last line is JSON (also written to --out).

    OMP_NUM_THREADS=1 python experiments/fill_ensemble.py --data prepared/bandai \
        --member mg=mg-bandai2 --member mgm=mg-bandai2:mirror --member st=stmg-bandai2 \
        --combo mg+mgm --combo mg+st --cache out/ens/val.npz --out docs/results/fill_ensemble_val_round18.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.checkpoint import load_checkpoint  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.features import mirror  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import cpu_name, resolve_precision  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402
from graphmoglow.reconstruction.mirror import mirror_precision  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried  # noqa: E402


def _fill(model, info, start_filler, w, hidden, bf16, skeleton=None, overrides=None):
    """`map`'s fill of windows w under hidden from the joint Gaussian's start; with `skeleton`,
    of the mirrored take (from the mirrored start), mirrored back; `overrides`: map settings."""
    cfg = chosen_map_config(model, info, bf16=bf16 or None, workers=1, **{"mirror": "off", **(overrides or {})})
    metric = cfg.anchor_metric if cfg.uses_precision else None
    start, precision = fill_start(start_filler, w, hidden, metric)
    if skeleton is None:
        return start, map_impute(model, w, hidden, start, cfg, start_precision=precision)[0]
    perm = skeleton.mirror_permutation()
    precision = mirror_precision(precision, hidden, perm)
    filled, _ = map_impute(model, mirror(w, skeleton), hidden[..., perm], mirror(start, skeleton), cfg,
                           start_precision=precision)
    return start, mirror(filled, skeleton)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--member", action="append", required=True, help="NAME=CHECKPOINT[:mirror][:KEY=VALUE...]; repeatable")
    ap.add_argument("--combo", action="append", default=[], help="NAME+NAME[+...]; repeatable")
    ap.add_argument("--start-from", default="mg-bandai2", help="the shipped file whose carried start is used")
    ap.add_argument("--kinds", default="paper")
    ap.add_argument("--joints", default="right_arm,left_leg,right_arm+left_leg,random4")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--split", default="val")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", required=True, help="npz of the members' fills (reused when present)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    w = data.windows(a.split).astype(np.float32)[:: a.every]
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    _, start_info = load_checkpoint(a.start_from)
    start_filler = baseline_from_carried(start_info["map_start"])
    cache_path = Path(a.cache)
    cache = dict(np.load(cache_path)) if cache_path.exists() else {}
    seconds: dict[str, float] = {}
    settings = [(k, j) for k in a.kinds.split(",") for j in a.joints.split(",")]
    for item in a.member:
        name, spec = item.split("=", 1)
        path, *flags = spec.split(":")
        overrides = {k: json.loads(v) for k, _, v in (f.partition("=") for f in flags if "=" in f)}
        todo = [(k, j) for k, j in settings if f"{name}|{k}|{j}" not in cache]
        if not todo:
            continue
        model, info = load_checkpoint(path)
        model.eval()
        model.set_bf16(bf16)
        for kind, joints in todo:
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, a.seed)
            t0 = time.perf_counter()
            start, filled = _fill(model, info, start_filler, w, hidden, bf16,
                                  data.skeleton if "mirror" in flags else None, overrides)
            seconds[f"{name}|{kind}|{joints}"] = round(time.perf_counter() - t0, 1)
            cache[f"{name}|{kind}|{joints}"] = filled.astype(np.float32)
            cache[f"start|{kind}|{joints}"] = start.astype(np.float32)
            cache_path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache_path, **cache)
            err = float(_per_window(filled, w, hidden).mean())
            print(f"{name:8s} {kind:6s} {joints:20s} {err:.4f} cm ({seconds[f'{name}|{kind}|{joints}']} s)", flush=True)
    names = [m.split("=", 1)[0] for m in a.member]
    rows = []
    for kind, joints in settings:
        hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], 10, kind, data.fps, a.seed)
        row = {"kind": kind, "joints": joints,
               "start_cm": float(_per_window(cache[f"start|{kind}|{joints}"], w, hidden).mean()), "cm": {}}
        for combo in names + a.combo:
            parts = combo.split("+")
            fill = np.mean([cache[f"{p}|{kind}|{joints}"] for p in parts], axis=0)
            row["cm"][combo] = float(_per_window(fill, w, hidden).mean())
        row["ratio_to_first"] = {c: e / row["cm"][names[0]] for c, e in row["cm"].items()}
        rows.append(row)
        print(f"{kind:6s} {joints:20s} start {row['start_cm']:.3f} "
              + " ".join(f"{c}:{e:.4f}({row['ratio_to_first'][c]:.3f})" for c, e in row["cm"].items()), flush=True)
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "precision": "bf16" if bf16 else "fp32",
              "split": a.split, "windows": int(len(w)), "members": a.member, "map_seconds": seconds, "rows": rows}
    save_json(Path(a.out), result)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
