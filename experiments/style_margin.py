"""Round 20: when ``style_gaussian`` should keep the joint Gaussian of every clip (its margin and floor).

``style_gaussian`` is fitted on the training split (``--exclude TEXT``: without the training clips
whose name contains TEXT, whose windows are then filled -- motion no component saw; without it:
every training clip, and the validation windows are filled).  Per setting (the paper protocol and
centred 0.25 / 0.5 / 1 s gaps x right arm, left leg, both, 4 random; seed-1 masks, every --every-th
window) it keeps each window's log-density under each component (`log_likelihoods`) and each
component's error, then scores the rule "the most likely style, if it beats the all-clips
component by MARGIN nats per observed coordinate and reaches FLOOR itself" over a grid: the
error as a ratio to the all-clips component's (the joint Gaussian), mean and worst over the
settings, and the share of windows that fell back.  JSON to --out (the grid and the per-setting
margins' percentiles).

    OMP_NUM_THREADS=1 python experiments/style_margin.py --data prepared/bandai --out out/r20/margin_val.json
    OMP_NUM_THREADS=1 python experiments/style_margin.py --data prepared/bandai --exclude elderly --out out/r20/margin_elderly.json
    OMP_NUM_THREADS=1 python experiments/style_margin.py --data prepared/bandai --clusters 7 --out out/r22/margin_val_k7.json

``--clusters K``: the groups are K clusters of the training clips (`cluster_clips`; the names are
not read), as a user whose clip names give no style gets them (round 22).
    python experiments/style_margin.py --show out/r20/margin_*.json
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
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.gap_train import kept_clip_arrays  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.baselines import StyleGaussianFiller  # noqa: E402

KINDS = ("paper", "gap0.25", "gap0.5", "gap1")
JOINTS = ("right_arm", "left_leg", "right_arm+left_leg", "random4")
MARGINS = (0.0, 0.05, 0.1, 0.15)
FLOORS = (-np.inf, 1.0, 1.2, 1.4)


def windows_and_filler(data, exclude: str, every: int, clusters: int = 0) -> tuple[np.ndarray, StyleGaussianFiller]:
    """The windows to fill and the mixture fitted without them (margin 0, no floor: the rule is
    applied here; `clusters` > 0: groups by `cluster_clips`, not by name)."""
    names = data.clip_names("train")
    kept = data.kept_clips("train", exclude)
    kw = {"clusters": clusters, "pattern": None} if clusters else {}
    filler = StyleGaussianFiller(margin=0.0, floor=-np.inf, **kw)
    filler.fit(kept_clip_arrays(data, "train", exclude), names=[n for n, k in zip(names, kept) if k])
    if not exclude:
        return data.windows("val").astype(np.float64)[::every], filler
    split = data.split("train")
    left_out = ~kept[split["window_clip"]]
    return split["clips"][left_out].astype(np.float64)[::every], filler


def rule_ratio(cell: dict, margin: float, floor: float) -> tuple[float, int]:
    """The rule's error / the all-clips component's, and how many windows fell back."""
    ll, err, n_obs = np.asarray(cell["ll"]), np.asarray(cell["err"]), np.asarray(cell["n_obs"])
    best = 1 + ll[:, 1:].argmax(axis=1)
    top = ll[np.arange(len(ll)), best]
    ok = ((top - ll[:, 0]) / n_obs > margin) & (top / n_obs >= floor)
    pick = np.where(ok, best, 0)
    return float(err[np.arange(len(ll)), pick].mean() / err[:, 0].mean()), int((~ok).sum())


def grid(cells: dict) -> list[dict]:
    out = []
    for margin in MARGINS:
        for floor in FLOORS:
            ratios, fell = zip(*(rule_ratio(c, margin, floor) for c in cells.values()))
            n = sum(len(c["n_obs"]) for c in cells.values())
            out.append({"margin": margin, "floor": None if np.isinf(floor) else floor, "mean_ratio": float(np.mean(ratios)),
                        "worst_ratio": float(np.max(ratios)), "fallback_share": sum(fell) / n})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data")
    ap.add_argument("--exclude", default="")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--clusters", type=int, default=0, help="groups by clustering the clips (K), not by name")
    ap.add_argument("--out")
    ap.add_argument("--show", nargs="+", metavar="JSON", help="print the grids of earlier runs side by side")
    a = ap.parse_args()
    if a.show:
        runs = [json.loads(Path(p).read_text()) for p in a.show]
        for i, g in enumerate(runs[0]["grid"]):
            line = f"margin {g['margin']:.2f} floor {g['floor'] if g['floor'] is not None else '-':>4}"
            for r in runs:
                h = r["grid"][i]
                tag = (r["exclude"] or "in content") + (f" k{r['clusters']}" if r.get("clusters") else "")
                line += f" | {tag}: mean {h['mean_ratio']:.3f} worst {h['worst_ratio']:.3f}" \
                        f" fallback {h['fallback_share']:.2f}"
            print(line)
        return 0
    if not a.data or not a.out:
        ap.error("--data and --out are required (or --show)")
    data = load_prepared(a.data)
    t0 = time.perf_counter()
    w, filler = windows_and_filler(data, a.exclude, a.every, a.clusters)
    result = {"command": " ".join(["python", *sys.argv]), "exclude": a.exclude, "clusters": a.clusters,
              "windows": int(len(w)), "groups": ["all", *filler.groups], "fit_s": round(time.perf_counter() - t0, 1),
              "settings": {}}
    cells = {}
    for kind in KINDS:
        for joints in JOINTS:
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], 10, kind, data.fps, 1)
            ll, n_obs = filler.log_likelihoods(w, hidden)
            err = np.stack([_per_window(c.fill(w, hidden), w, hidden) for c in filler.components], axis=1)
            cells[f"{kind}|{joints}"] = {"ll": ll.tolist(), "err": err.tolist(), "n_obs": n_obs.tolist()}
            best = 1 + ll[:, 1:].argmax(axis=1)
            d = (ll[np.arange(len(ll)), best] - ll[:, 0]) / n_obs
            top = ll[np.arange(len(ll)), best] / n_obs
            result["settings"][f"{kind}|{joints}"] = {
                "margin_pct_5_50_95_max": np.percentile(d, [5, 50, 95, 100]).round(4).tolist(),
                "top_pct_0_5_50": np.percentile(top, [0, 5, 50]).round(4).tolist(),
                "ratio_no_rule": rule_ratio(cells[f"{kind}|{joints}"], -np.inf, -np.inf)[0]}
            print(kind, joints, result["settings"][f"{kind}|{joints}"], flush=True)
    result["grid"] = grid(cells)
    save_json(Path(a.out), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
