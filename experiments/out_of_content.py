"""The out-of-content study (issue 22): fill motion whose content the model never saw.

A GapFlow trained with ``train-gap --exclude TEXT`` (no training or validation clip whose name
contains TEXT), an MG trained with ``train --set exclude=TEXT`` filling by ``map`` (its kind's
chosen settings, from the joint Gaussian of the reduced split) and the joint Gaussian fitted on
the same reduced training split fill the windows of the left-out clips of the *training* split
(motion none saw; the test split stays untouched).  ``--in-content`` scores the same methods on
the validation windows of the kept clips (the content they did see), for comparison.
``--details NPZ`` keeps, per setting and window, the errors and what `map` reports (its start's
and its result's objective), for the study of a rule that knows when the model does not know.  Settings: the paper protocol and centred 0.5 / 1 s gaps x right arm, left leg,
both, 4 random (`masks.protocol_mask`, seed 1), scored by `gap_table.score`.  The same table
for the model trained on everything (``--full``) shows what leaving the content out cost.

    python experiments/out_of_content.py --data prepared/bandai --exclude elderly \
        --checkpoint out/gap/no_elderly/best.pt --full out/gap/main/best.pt \
        --out docs/results/out_of_content.json
    python experiments/out_of_content.py --data prepared/bandai --exclude elderly \
        --map out/ooc/mg_no_elderly/best.pt --out docs/results/out_of_content_map_elderly.json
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

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.gap_train import kept_clip_arrays  # noqa: E402
from graphmoglow.gapflow_io import load_gapflow  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.checkpoint import load_checkpoint  # noqa: E402
from graphmoglow.precision import resolve_precision  # noqa: E402
from graphmoglow.reconstruction.guard import typicality  # noqa: E402
from graphmoglow.reconstruction import (MAP_START, chosen_map_config, fill_start, fit_baseline, map_impute,  # noqa: E402
                                        parse_start)
from graphmoglow.reconstruction.gapfill import gap_fill  # noqa: E402

KINDS = ("paper", "gap0.5", "gap1")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--exclude", required=True, help="the text the left-out clips' names contain")
    ap.add_argument("--checkpoint", help="GapFlow trained with --exclude")
    ap.add_argument("--full", help="GapFlow trained on every clip, for comparison")
    ap.add_argument("--map", help="MG/STMG trained with train.exclude: its map fill")
    ap.add_argument("--in-content", action="store_true", help="fill the kept clips' validation windows instead")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--every", type=int, default=1, help="every k-th window")
    ap.add_argument("--details", help="npz of per-window errors and map's objectives")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    skel, fps = data.skeleton, data.fps
    left_out = ~data.kept_clips("train", a.exclude)  # the clips `train-gap --exclude` leaves out
    windows = windows_of(data, a.exclude, a.in_content, a.every)
    jg = fitted_without(data, a.exclude)
    fillers = {"joint_gaussian (without)": lambda w, h: jg.fill(w, h)}
    details: dict[str, np.ndarray] = {}
    if a.map:
        flow, info = load_checkpoint(a.map)
        cfg = chosen_map_config(flow, info, bf16=resolve_precision("auto", "cpu") == "bf16")

        def run_map(w, h, key):
            start, precision = fill_start(jg, w, h, cfg.anchor_metric if cfg.uses_precision else None)
            out, rep = map_impute(flow, w, h, start, cfg, start_precision=precision)
            details.update({f"{key}/jg_error": _per_window(start, w, h), f"{key}/map_error": _per_window(out, w, h),
                            f"{key}/start_objective": rep.start_objective, f"{key}/final_objective": rep.final_objective,
                            f"{key}/n_hidden": h.sum(axis=(1, 2)) * 3,
                            f"{key}/typicality": typicality(flow, start, h)})
            return out

        fillers["map (without)"] = run_map
    for label, path in (("gap (without)", a.checkpoint), ("gap (all clips)", a.full)):
        if path:
            model, _ = load_gapflow(path)
            model.set_bf16(False)
            fillers[label] = lambda w, h, m=model: gap_fill(m, w, h, seed=1)[0]
    rows = []
    kinds = a.kinds.split(",")
    for kind in kinds:
        for joints in JOINTS:
            hidden = protocol_mask(joints, skel, len(windows), windows.shape[1], 10, kind, fps, 1)
            for label, fill in fillers.items():
                t0 = time.perf_counter()
                filled = fill(windows, hidden, f"{kind}/{joints}") if label.startswith("map") else fill(windows, hidden)
                r = {"kind": kind, "joints": joints, "method": label, **score(filled, windows, hidden, skel, fps),
                     "wall_s": round(time.perf_counter() - t0, 2)}
                rows.append(r)
                print(json.dumps(r), flush=True)
        if a.details:  # after every setting: a stopped run keeps what it measured
            np.savez(a.details, **details)
    meta = {"command": " ".join(["python", *sys.argv]), "exclude": a.exclude, "n_windows": len(windows),
            "windows": "validation, kept clips" if a.in_content else "training split, left-out clips",
            "n_clips_left_out": int(left_out.sum()), "rows": rows}
    save_json(Path(a.out), meta)
    labels = list(fillers)
    learned = [x for x in labels if not x.startswith("joint")]
    print("| setting | " + " | ".join(labels) + " | " + " | ".join(f"{x} / JG" for x in learned)
          + " |\n|---|" + "---|" * (len(labels) + len(learned)))
    for kind in kinds:
        for joints in JOINTS:
            cell = {r["method"]: r["error_cm"] for r in rows if r["kind"] == kind and r["joints"] == joints}
            print(f"| {joints}, {kind} | " + " | ".join(f"{cell[x]:.2f}" for x in labels) + " | "
                  + " | ".join(f"{cell[x] / cell['joint_gaussian (without)']:.2f}" for x in learned) + " |")
    return 0


def windows_of(data, exclude: str, in_content: bool, every: int = 1) -> np.ndarray:
    """Every `every`-th window this study fills: the left-out clips' training windows, or (in
    content) the kept clips' validation windows."""
    if in_content:
        w = data.windows("val")[data.kept_clips("val", exclude)[data.split("val")["window_clip"]]]
    else:
        w = data.windows("train")[~data.kept_clips("train", exclude)[data.split("train")["window_clip"]]]
    return w[::every].astype(np.float32)


def load_study(data_dir: str, exclude: str, checkpoint: str):
    """(prepared data, the flow trained without `exclude` in fp32, `fitted_without`) -- what the
    guard studies (choose_guard.py, guard_fire_rate.py) start from."""
    data = load_prepared(data_dir)
    model, _ = load_checkpoint(checkpoint)
    model.set_bf16(False)
    return data, model, fitted_without(data, exclude)


def fitted_without(data, exclude: str):
    """`map`'s start fitted on the training clips a run without `exclude` keeps (and their names)."""
    name, kw = parse_start(MAP_START)
    names = [n for n, k in zip(data.clip_names("train"), data.kept_clips("train", exclude)) if k]
    return fit_baseline(name, kept_clip_arrays(data, "train", exclude), kw, names=names)


def _per_window(filled: np.ndarray, truth: np.ndarray, hidden: np.ndarray) -> np.ndarray:
    """(N,) mean Euclidean error (cm) of each window's hidden markers."""
    from graphmoglow.features import split

    d = np.linalg.norm(split(filled)[0] - split(truth)[0], axis=-1)
    return (d * hidden).sum(axis=(1, 2)) / np.maximum(1, hidden.sum(axis=(1, 2)))


if __name__ == "__main__":
    sys.exit(main())
