"""Ship trained runs as `models/<kind>-bandai2.pt` with everything `reconstruct` needs inside.

For each ``KIND=RUN`` (RUN/best.pt of `graphmoglow train`): `checkpoint.export_weights` with
the coupling networks in bfloat16, ``mask_fill`` "mean" (round 2's validation choice), the
kind's `map` settings (`reconstruction.chosen.MAP_SETTINGS`), the `map` start fitted on the
prepared folder's training split (`reconstruction.chosen.MAP_START`, the joint Gaussian, in its
compact float32 form), the training split's bone lengths (for takes of other skeletons) and the
reference of `map`'s out-of-content guard (`reconstruction.guard.validation_reference` on the
validation split).  Then the exact NLL on the validation and test splits.  Last line: JSON.
``--guard-only`` re-exports the shipped files onto themselves with a fresh guard reference
(nothing else changes; no NLL); ``--start-only`` with the start refitted (or read from
--start-cache) and then a fresh guard reference (the weights unchanged; no NLL); ``--experts
STYLE=RUN,...`` packs fine-tuned runs (RUN/best.pt of experiments/style_finetune.py) into the
shipped file as its style experts (`reconstruction.experts`, int8 deltas from the shipped
weights; nothing else changes), with each expert's and the shipped weights' NLL on the
validation windows of its style.

    python experiments/ship_models.py --data prepared/bandai mg=out/long/mg stmg=out/long/stmg
    python experiments/ship_models.py --data prepared/bandai --guard-only mg stmg
    python experiments/ship_models.py --data prepared/bandai --start-only mg
    python experiments/ship_models.py --data prepared/bandai --experts active=out/r24/ft_active,... mg
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from graphmoglow.checkpoint import export_weights, load_checkpoint
from graphmoglow.data import load_prepared
from graphmoglow.evaluate import nll_of
from graphmoglow.metrics.bones import reference_lengths
from graphmoglow.precision import cpu_name
from graphmoglow.reconstruction.chosen import MAP_SETTINGS, MAP_START
from graphmoglow.reconstruction.guard import validation_reference
from graphmoglow.reconstruction.map_config import check_map_settings
from graphmoglow.reconstruction.starts import fit_baseline, parse_start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="KIND=RUN")
    ap.add_argument("--data", required=True, help="the prepared folder the runs were trained on")
    ap.add_argument("--models", default="models", help="where the shipped files go")
    ap.add_argument("--start-cache", help="npz of the fitted start: read if it exists, else written (refits take minutes)")
    ap.add_argument("--guard-only", action="store_true", help="only refresh the shipped files' guard reference")
    ap.add_argument("--start-only", action="store_true", help="only refit the shipped files' start (and guard)")
    ap.add_argument("--experts", help="STYLE=RUN,...: only pack these runs into the shipped file as its style experts")
    a = ap.parse_args()
    data = load_prepared(a.data)
    if a.experts:
        for kind in a.runs:
            print(json.dumps(_ship_experts(Path(a.models) / f"{kind}-bandai2.pt", a.experts, data)), flush=True)
        return
    if a.guard_only:
        for kind in a.runs:
            dst = Path(a.models) / f"{kind}-bandai2.pt"
            print(kind, json.dumps(_refresh_guard(dst, data)), flush=True)
        return
    train = data.clips("train")
    t0 = time.perf_counter()
    name, params = parse_start(MAP_START)
    if a.start_cache and Path(a.start_cache).exists():
        with np.load(a.start_cache) as z:
            arrays = {k: z[k] for k in z.files}
    else:
        arrays = fit_baseline(name, train, params, names=data.clip_names("train")).to_arrays(compact=True)
        if a.start_cache:
            np.savez(a.start_cache, **arrays)
    start = {"name": name, "arrays": arrays}
    fit_s = time.perf_counter() - t0
    bones = reference_lengths(train, data.skeleton).tolist()
    out = {"data": a.data, "start": MAP_START, "start_fit_s": round(fit_s, 1), "cpu": cpu_name(), "models": {}}
    if a.start_only:
        for kind in a.runs:
            dst = Path(a.models) / f"{kind}-bandai2.pt"
            export_weights(dst, dst, torch.bfloat16, map_start=start)
            out["models"][kind] = {"ood_guard": _refresh_guard(dst, data), "mb": round(dst.stat().st_size / 2**20, 2)}
            print(kind, json.dumps(out["models"][kind]), flush=True)
        print(json.dumps(out))
        return
    for item in a.runs:
        kind, run = item.split("=", 1)
        check_map_settings(MAP_SETTINGS[kind])
        dst = Path(a.models) / f"{kind}-bandai2.pt"
        written = export_weights(Path(run) / "best.pt", dst, torch.bfloat16, {"mask_fill": "mean"},
                                 map_settings=MAP_SETTINGS[kind], map_start=start, data={"bone_length_cm": bones})
        guard = _refresh_guard(dst, data)
        nll = {s: nll_of(str(dst), a.data, s, precision="fp32")["nats_per_dim"] for s in ("val", "test")}
        out["models"][kind] = {**written, "nll_nats_per_dim": nll, "mb": round(written["bytes"] / 2**20, 2),
                               "ood_guard": guard}
        print(kind, json.dumps(out["models"][kind]), flush=True)
    print(json.dumps(out))


def _ship_experts(dst: Path, spec: str, data) -> dict:
    """Pack the runs of `spec` (STYLE=RUN,...) into `dst` as its style experts; what was packed,
    with each style's validation NLL (nats per dimension, its own windows) under the shipped
    weights and under the packed expert."""
    from graphmoglow.metrics.errors import dataset_nll
    from graphmoglow.reconstruction.experts import StyleExperts, pack_experts
    from graphmoglow.reconstruction.starts import baseline_from_carried

    model, info = load_checkpoint(dst)
    groups = list(baseline_from_carried(info["map_start"]).groups)
    runs = dict(item.split("=", 1) for item in spec.split(","))
    states = {s: torch.load(Path(r) / "best.pt", map_location="cpu", weights_only=False)["model"] for s, r in runs.items()}
    entry = pack_experts(model.state_dict(), states, groups)
    experts = StyleExperts(model, entry)
    val = data.split("val")
    names = [str(n) for n in val["clip_names"]]
    windows = data.windows("val").astype(np.float32)
    out = {"checkpoint": str(dst), "cpu": cpu_name(), "styles": {}}
    for style in runs:
        rows = np.array([f"_{style}_" in names[c] for c in val["window_clip"]])
        nll = {k: dataset_nll(flow, windows[rows], 64)["nats_per_dim"] for k, flow in
               (("shipped", model), ("expert", experts.flow(style)))}
        out["styles"][style] = {"run": runs[style], "val_windows": int(rows.sum()), "nll_nats_per_dim": nll}
    written = export_weights(dst, dst, torch.bfloat16, style_experts=entry)
    out["mb"] = round(written["bytes"] / 2**20, 2)
    return out


def _refresh_guard(dst: Path, data) -> dict:
    """Compute the shipped model's guard reference (its carried start fills the validation windows)
    and re-export the file onto itself with it; returns the reference."""
    from graphmoglow.reconstruction.starts import baseline_from_carried

    model, info = load_checkpoint(dst)
    filler = baseline_from_carried(info["map_start"])
    reference = validation_reference(model, data.windows("val").astype(np.float32), data.skeleton, data.fps, filler)
    export_weights(dst, dst, torch.bfloat16, ood_guard=reference)
    return reference


if __name__ == "__main__":
    main()
