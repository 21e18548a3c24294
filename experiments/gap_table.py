"""Issue 10's one table: every gap-filling method x model x setting, on one split.

Methods: linear / cubic interpolation, PCA, the per-frame and the spatio-temporal conditional
Gaussian, its joint (whole-take) form, time-delay PCA, the mixture of joint Gaussians over the
training styles (``style_gaussian``; all fitted on train), and per model `fill`
(8 candidates, mean) and `map` (`reconstruction.chosen_map_config` per model, from
`reconstruction.chosen.MAP_START`; where a
model's default is 0 steps, `map` returns its start and is not rerun; where the checkpoint
carries an out-of-content guard, `map` is guarded as ``reconstruct``'s default is, and the row
says how many windows it set back; where it carries style experts, each window is filled with the
expert of the style the start picks, where the gate lets it (`MapConfig.style_gate`), as
``reconstruct``'s default does).  Settings: the paper's protocol
(hidden in the first H frames), gaps of 0.25 / 0.5 / 1 / 2 s centred in the window, and random
dropouts (``random:RATE:MEANLEN``), each for the right arm, the left leg, both and 4 random
markers (`masks.protocol_mask`).  Per cell (`metrics.reconstruction.reconstruction_scores`, the
scorer of `reproduce` too): the hidden-marker error (cm), and over the reconstructed frames (each
window cropped to its first..last hidden frame) the bone-length RMSE (cm, against the true
crops' mean bone lengths) and the foot skate (cm/s); the ground truth's on the same crops is
printed once per setting.  Every baseline is fitted by `reconstruction.fit_baseline`.  The spatio-temporal Gaussians use the parameters chosen on
validation (`reconstruction.chosen.BASELINE_PARAMS`: frames t-8..t+8, ridge 1e-4 cm^2, by
experiments/choose_baselines.py; the joint one t-12..t+12, 1e-4, by
experiments/choose_joint_gaussian.py); time-delay PCA
chooses its own on the validation split per joint setting (1 s gaps).  Writes JSON, prints
markdown (`--show JSON` prints an earlier run's).

    python experiments/gap_table.py --data prepared/bandai_v2 --split test --every 2 \
        --checkpoint mg=mg-bandai2 --checkpoint stmg=stmg-bandai2 --out out/gap_table_test.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from graphmoglow.atomic import save_json
from graphmoglow.gapflow_io import load_model
from graphmoglow.reconstruction.chosen import GAP_SAMPLES
from graphmoglow.reconstruction.density import density_for
from graphmoglow.reconstruction.experts import experts_apply, experts_of, picked_styles
from graphmoglow.reconstruction.guard import guard_map_fill
from graphmoglow.reconstruction.job import parse_map_sets
from graphmoglow.data import load_prepared
from graphmoglow.masks import protocol_mask
from graphmoglow.metrics.reconstruction import reconstruction_scores
from graphmoglow.precision import add_precision_arguments, resolve_precision
from graphmoglow.reconstruction import (MAP_START, chosen_map_config, fill_start, fit_baseline, map_impute,
                                        parse_start, reconstruct)

JOINTS = ("right_arm", "left_leg", "right_arm+left_leg", "random4")
KINDS = ("paper", "gap0.25", "gap0.5", "gap1", "gap2", "random:0.02:10")
BASELINE_METHODS = ("linear", "cubic", "pca", "gaussian", "st_gaussian", "joint_gaussian", "td_pca", "style_gaussian")
#: every non-learned fill a row's best classical baseline is taken from (the capture-software
#: fills come from experiments/practice_fills_table.py runs merged with ``--show``); not
#: ``style_gaussian``, the project's own mixture of Gaussians over the training styles (round 20)
CLASSICAL = tuple(b for b in BASELINE_METHODS if b != "style_gaussian") + ("quintic", "pattern", "rigid")


def score(filled: np.ndarray, truth: np.ndarray, hidden: np.ndarray, skel, fps: float) -> dict:
    """The cell of one method: `metrics.reconstruction.reconstruction_scores` under this table's keys."""
    r = reconstruction_scores(filled, truth, hidden, skel, fps)
    return {"error_cm": r["hidden_marker_error_cm"], "bone_rmse_cm": r["bone_rmse_cm"], "skate_cm_s": r["skate_cm_s"]}


def tables(meta: dict) -> tuple[list[dict], str]:
    """The table's three tables as ``{"caption", "columns", "rows"}`` (cells as printed; the
    results page's form, experiments/results_page.py): hidden-marker error per method, `map` /
    `gap` against the row's best classical fill, bone RMSE / foot skate per method; and the
    seconds per setting (median) line."""
    rows = meta["rows"]
    cols = []
    for r in rows:
        c = (r["method"], r["model"])
        if c not in cols and r["method"] != "ground truth":
            cols.append(c)
    names = [m if mdl is None else f"{m} {mdl.upper()}" for m, mdl in cols]
    settings = []
    for r in rows:
        if (r["joints"], r["kind"]) not in settings:
            settings.append((r["joints"], r["kind"]))
    cell = {(r["joints"], r["kind"], r["method"], r["model"]): r for r in rows}
    errors = []
    for j, k in settings:
        vals = [cell.get((j, k, m, mdl)) for m, mdl in cols]
        best = min((v["error_cm"] for v in vals if v), default=None)
        errors.append([f"{j}, {k}"] + ["" if v is None else (f"**{v['error_cm']:.2f}**" if v["error_cm"] == best
                                                            else f"{v['error_cm']:.2f}") for v in vals])
    out = [{"caption": f"Hidden-marker error (cm), {meta['split']} split, {meta['n_windows']} windows; best per row "
                       "in bold.", "columns": ["setting"] + names, "rows": errors}]
    map_models = [(m, mdl) for m, mdl in cols if m in ("map", "gap")]
    if map_models:
        present = [b for b in CLASSICAL if any(m == b for m, _ in cols)]
        ratio_rows = []
        for j, k in settings:
            classical = [(cell[(j, k, b, None)]["error_cm"], b) for b in CLASSICAL if (j, k, b, None) in cell]
            if not classical:
                continue
            best, name = min(classical)
            ratios = [cell.get((j, k, m, x)) for m, x in map_models]
            ratio_rows.append([f"{j}, {k}", f"{name} {best:.2f}"]
                              + ["" if r is None else f"{r['error_cm'] / best:.2f}" for r in ratios])
        out.append({"caption": "`map` / `gap` / the best classical baseline of the row (" + ", ".join(present)
                               + "); target <= 0.7.",
                    "columns": ["setting", "best classical"] + [f"{m} {x.upper()}" for m, x in map_models],
                    "rows": ratio_rows})
    bone_rows = []
    for j, k in settings:
        gt = cell.get((j, k, "ground truth", None))
        vals = [cell.get((j, k, m, mdl)) for m, mdl in cols]
        bone_rows.append([f"{j}, {k}", f"{gt['skate_cm_s']:.1f}"]
                         + ["" if v is None else f"{v['bone_rmse_cm']:.2f} / {v['skate_cm_s']:.1f}" for v in vals])
    out.append({"caption": "Bone-length RMSE (cm) / foot skate (cm/s) of the reconstructed frames (ground truth: "
                           "0 / its skate).", "columns": ["setting", "ground truth skate"] + names, "rows": bone_rows})
    walls = {}
    for r in rows:
        if r["method"] != "ground truth":
            walls.setdefault(" ".join(x for x in (r["method"], (r["model"] or "").upper()) if x), []).append(r["wall_s"])
    return out, ", ".join(f"{k} {np.median(v):.1f}" for k, v in walls.items())


def render(meta: dict) -> str:
    """Markdown of `tables`."""
    parts, walls = tables(meta)
    out = []
    for t in parts:
        out += [t["caption"], "", "| " + " | ".join(t["columns"]) + " |", "|" + "---|" * len(t["columns"])]
        out += ["| " + " | ".join(r) + " |" for r in t["rows"]] + [""]
    return "\n".join(out + ["Seconds per setting (median): " + walls])


def merge(metas: list[dict]) -> dict:
    """Runs on the same split and masks, one table: a cell (setting, method, model) keeps its first
    row; the rows in the order of the largest run (a partial rerun merged onto a full table keeps
    its layout), which also gives the table's other fields; ``merged_commands`` lists every run's."""
    first = metas[0]
    for meta in metas[1:]:
        if (meta["split"], meta["every"], meta["seed"], meta["n_windows"]) != (first["split"], first["every"], first["seed"], first["n_windows"]):
            raise SystemExit("gap_table --show: the runs differ in split / every / seed; they cannot share a table")
    rows, seen = [], set()
    for meta in metas:
        for r in meta["rows"]:
            key = (r["kind"], r["joints"], r["method"], r["model"])
            if key not in seen:
                seen.add(key)
                rows.append(r)
    if len(metas) == 1:
        return {**first, "rows": rows}
    ref = max(metas, key=lambda m: len(m["rows"]))
    place = {(r["kind"], r["joints"], r["method"], r["model"]): i for i, r in enumerate(ref["rows"])}
    rows.sort(key=lambda r: place.get((r["kind"], r["joints"], r["method"], r["model"]), len(place)))
    return {**ref, "rows": rows, "models": {k: v for meta in metas for k, v in meta["models"].items()},
            "merged_commands": [meta.get("command") for meta in metas]}


def density_sets(name: str, reverse: list[str], expert: list[str], map_set: list[str] = ()) -> dict:
    """The `MapConfig` fields of --reverse / --expert / --map-set for model NAME (`density.density_for`
    reads the first two)."""
    sets = parse_map_sets([c for n, _, c in (m.partition("=") for m in map_set) if n == name])
    for n, _, c in (r.partition("=") for r in reverse):
        if n == name:
            sets["reverse_model"] = c
    for n, _, c in (e.partition("=") for e in expert):
        if n == name:
            sets["expert"], sets["expert_weight"] = c.rpartition("@")[0], float(c.rpartition("@")[2])
    return sets


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--show", metavar="JSON", nargs="+",
                    help="print the markdown of earlier runs' JSON (several: merged, e.g. one run per model) and exit")
    ap.add_argument("--data")
    ap.add_argument("--split", default="test", choices=["val", "test"])
    ap.add_argument("--every", type=int, default=1, help="use every k-th window of the split")
    ap.add_argument("--checkpoint", action="append", default=[], help="MODEL=CKPT (repeatable)")
    ap.add_argument("--reverse", action="append", default=[], metavar="MODEL=CKPT",
                    help="map's reversed term of MODEL scored by CKPT (a run of --set direction=reversed)")
    ap.add_argument("--expert", action="append", default=[], metavar="MODEL=CKPT@W",
                    help="map's density of MODEL: (1 - W) x its own log-likelihood + W x CKPT's, both directions")
    ap.add_argument("--map-set", action="append", default=[], metavar="MODEL=KEY=VALUE",
                    help="a MapConfig field of MODEL's map over its chosen settings (reconstruct's --map-set)")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--joints", default=",".join(JOINTS))
    ap.add_argument("--methods", default=",".join(BASELINE_METHODS) + ",fill,map,gap")
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--gap-samples", type=int, default=GAP_SAMPLES, help="draws a GapFlow fill averages")
    add_precision_arguments(ap)
    ap.add_argument("--seed", type=int, default=2, help="mask seed (2 = the test masks of choose_baselines)")
    ap.add_argument("--out")
    ap.add_argument("--section", nargs=3, metavar=("TITLE", "LOG", "COMMAND"),
                    help="with --show: also write the merged table to --out as a results-page section")
    ap.add_argument("--merged", metavar="JSON", help="with --show: also write the merged runs (one run's form)")
    a = ap.parse_args()
    if a.show:
        meta = merge([json.loads(Path(p).read_text()) for p in a.show])
        if a.merged:
            save_json(Path(a.merged), meta)
        if a.section:  # the results page's section (experiments/results_page.py)
            title, log, command = a.section
            parts, walls = tables(meta)
            save_json(Path(a.out or ap.error("--section needs --out")),
                      {"title": title, "tables": [{**t, "name": f"gap_{i}", "source": {"log": log, "command": command}}
                                                  for i, t in enumerate(parts)],
                       "seconds_per_setting_median": walls})
        print(render(meta))
        return 0
    if not a.data or not a.out:
        ap.error("--data and --out are required (or --show JSON)")

    data = load_prepared(a.data)
    skel, fps = data.skeleton, data.fps
    truth = data.windows(a.split)[:: a.every].astype(np.float32)
    val = data.windows("val")
    n, t_len, _ = truth.shape
    models = {}
    for item in a.checkpoint:
        name, _, path = item.partition("=")
        model, info = load_model(path)
        model.eval()
        models[name] = (model, info)
    densities = {name: density_for(model, chosen_map_config(model, info, **density_sets(name, a.reverse, a.expert, a.map_set)))
                 for name, (model, info) in models.items()}  # loaded once, not per setting
    style_experts = {name: experts_of(model, info) for name, (model, info) in models.items()}  # None: carries none
    methods = a.methods.split(",")
    train, names = data.clips("train"), data.clip_names("train")
    start_name, start_kwargs = parse_start(MAP_START)  # the start map's settings were chosen from
    fitted = {b: fit_baseline(b, train, names=names) for b in BASELINE_METHODS if b in methods and b != "td_pca"}
    same = start_name in fitted and not start_kwargs  # the start is a column already: fitted once
    start_filler = fitted[start_name] if same else fit_baseline(start_name, train, start_kwargs, names=names)
    rows: list[dict] = []
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def save():  # after every setting, atomically: a stopped run keeps what it finished
        meta = {"data": a.data, "split": a.split, "every": a.every, "n_windows": n, "seed": a.seed,
                "models": {k: {"checkpoint": c, "step": models[k][1]["step"]} for k, c in
                           (i.partition("=")[::2] for i in a.checkpoint)},
                "reverse": a.reverse, "expert": a.expert, "map_set": a.map_set,
                "torch_threads": torch.get_num_threads(), "rows": rows}
        save_json(out, meta)

    def add(kind, joints, method, model_name, res, wall):
        rows.append({"kind": kind, "joints": joints, "method": method, "model": model_name, **res, "wall_s": wall})
        print(f"{kind:15s} {joints:20s} {method:12s} {model_name or '':5s} err {res['error_cm']:.3f} "
              f"bone {res['bone_rmse_cm']:.3f} skate {res['skate_cm_s']:.1f} ({wall:.0f} s)", flush=True)

    td = {}
    for joints in a.joints.split(","):
        if "td_pca" in methods:
            val_mask = protocol_mask(joints, skel, len(val), val.shape[1], 10, "gap1", fps, a.seed - 1)
            td[joints] = fit_baseline("td_pca", train, {}, val, val_mask)
    for kind in a.kinds.split(","):  # kinds outermost: a stopped run has every joint setting of a kind
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, skel, n, t_len, 10, kind, fps, a.seed)
            rows.append({"kind": kind, "joints": joints, "method": "ground truth", "model": None,
                         **score(truth, truth, hidden, skel, fps), "wall_s": 0.0})
            for method in BASELINE_METHODS:
                if method not in methods:
                    continue
                filler = td[joints] if method == "td_pca" else fitted[method]
                t0 = time.perf_counter()
                filled = filler.fill(truth, hidden)
                add(kind, joints, method, None, score(filled, truth, hidden, skel, fps), time.perf_counter() - t0)
            starts = {}  # map's start and the precision its anchor metric reads, per metric
            for name, (model, info) in models.items():
                if info.get("kind") == "gapflow":
                    if "gap" in methods:
                        t0 = time.perf_counter()
                        filled = reconstruct(model, truth, hidden, "gap", samples=a.gap_samples, seed=a.seed)
                        add(kind, joints, "gap", name, score(filled, truth, hidden, skel, fps), time.perf_counter() - t0)
                    continue
                if "fill" in methods:
                    t0 = time.perf_counter()
                    filled = reconstruct(model, truth, hidden, "fill", samples=a.samples, seed=a.seed)
                    add(kind, joints, "fill", name, score(filled, truth, hidden, skel, fps), time.perf_counter() - t0)
                cfg = chosen_map_config(model, info, bf16=(resolve_precision(a.precision, 'cpu') == 'bf16') or None,
                                        **density_sets(name, a.reverse, a.expert, a.map_set))
                if "map" in methods and cfg.steps > 0:
                    t0 = time.perf_counter()  # map's time includes its start and the start's precision
                    metric = cfg.anchor_metric if cfg.uses_precision else None
                    if metric not in starts:
                        starts[metric] = (*fill_start(start_filler, truth, hidden, metric), picked_styles(start_filler))
                    start, precision, styles = starts[metric]
                    experts = style_experts[name] if experts_apply(cfg, model, densities[name], styles) else None
                    extras: dict = {}
                    if experts is not None:  # as reconstruct's default
                        filled = reconstruct(model, truth, hidden, "map", start=start, map_config=cfg,
                                             start_precision=precision, experts=experts, styles=styles, extras=extras)
                    else:
                        filled, _ = map_impute(densities[name], truth, hidden, start, cfg, start_precision=precision)
                    filled, guard = guard_map_fill(model, info, cfg, hidden, filled, start)  # as reconstruct's default
                    fired = guard.get("fired")
                    by_expert = sum(s is not None for s in extras.get("map_filled_by", []))
                    add(kind, joints, "map", name, {**score(filled, truth, hidden, skel, fps), "guard_fired": fired,
                                                    "expert_takes": by_expert}, time.perf_counter() - t0)
            save()
    print(render(json.loads(out.read_text())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
