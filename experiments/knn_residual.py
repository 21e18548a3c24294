"""Round 23: is what a Gaussian fill gets wrong predictable from its nearest training windows?

Issue 22's right-arm gaps inside a take stay at 0.73-0.78 x the joint Gaussian.  A linear fill
leaves a residual (truth - fill) that no linear function of the observed markers predicts; this
asks whether a non-linear one does.  Per setting (one centred gap, the same mask for every window):
the training clips are cut into 80-frame windows every 10 frames and split in two halves by clip;
each half's windows are filled by the baseline fitted on the other half (cross-fitted, so their
residuals are out of sample, as a new take's would be).  A validation window's fill (the baseline
fitted on every training clip) is then corrected by alpha x the kernel-weighted mean residual of
its K nearest training windows, by the distance between the filled windows over the gap and
MARGIN frames either side (every joint and the controls, standardised).  The error ratio to the
uncorrected fill is written per (margin, K, alpha): the best of the grid is an optimistic figure,
chosen on the windows it is scored on.

    OMP_NUM_THREADS=1 python experiments/knn_residual.py --data prepared/bandai --out docs/results/knn_residual_val_round23.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.features import split  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.starts import fit_baseline  # noqa: E402

T_LEN, STRIDE = 80, 10


def _dense_windows(clips: list[np.ndarray], idx: list[int]) -> np.ndarray:
    """Every 80-frame window of the clips `idx`, one every STRIDE frames."""
    return np.asarray([clips[i][s : s + T_LEN] for i in idx for s in range(0, len(clips[i]) - T_LEN + 1, STRIDE)],
                      dtype=np.float64)


def _corrections(fv, base, val, hv, ft, r_tr, a, b, margins, ks, alphas) -> dict[str, float]:
    """The error ratio of each corrected fill to the plain one (`fv`, error `base` cm), by margin, K and alpha."""
    out = {}
    for margin in margins:
        lo, hi = max(0, a - margin), min(T_LEN, b + margin)

        def feat(x):
            pose = split(x)[0][:, lo:hi]
            p = pose - pose[:, :, :1]
            return np.concatenate([p.reshape(len(x), -1), x[:, lo:hi, -3:].reshape(len(x), -1) * 10], axis=1)

        f_tr, f_v = feat(ft), feat(fv)
        mu, sd = f_tr.mean(0), f_tr.std(0) + 1e-6
        f_tr, f_v = (f_tr - mu) / sd, (f_v - mu) / sd
        d2 = (f_v**2).sum(1)[:, None] + (f_tr**2).sum(1)[None] - 2 * f_v @ f_tr.T
        order = np.argsort(d2, axis=1)
        for k in ks:
            nn = order[:, :k]
            dk = np.take_along_axis(d2, nn, 1)
            w = np.exp(-(dk - dk[:, :1]) / (np.median(dk, axis=1, keepdims=True)))
            w /= w.sum(1, keepdims=True)
            r_hat = np.einsum("nk,nkjc->njc", w, r_tr[nn].reshape(len(val), k, -1, 3)).reshape(len(val), b - a, -1, 3)
            for alpha in alphas:
                corr = fv.copy()
                split(corr)[0][:, a:b] += alpha * r_hat * hv[:, a:b, :, None]  # a view of corr's pose
                out[f"m{margin}_k{k}_a{alpha}"] = float(_per_window(corr, val, hv).mean() / base)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--baseline", default="joint_gaussian")
    ap.add_argument("--cells", default="gap1:right_arm,gap0.5:right_arm", help="KIND:JOINTS,... (centred gaps)")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    clips, names = data.clips("train"), data.clip_names("train")
    fold = np.random.default_rng(0).integers(0, 2, len(clips))
    halves = [[i for i in range(len(clips)) if fold[i] == f] for f in (0, 1)]
    fit = {f: fit_baseline(a.baseline, [clips[i] for i in halves[1 - f]], None, names=[names[i] for i in halves[1 - f]])
           for f in (0, 1)}
    full = fit_baseline(a.baseline, clips, None, names=names)
    val = data.windows("val").astype(np.float64)[:: a.every]
    rows = []
    for cell in a.cells.split(","):
        kind, joints = cell.split(":")
        t0 = time.perf_counter()
        hv = protocol_mask(joints, data.skeleton, len(val), T_LEN, 10, kind, data.fps, a.seed)
        fv = full.fill(val, hv)
        parts = [(w, fit[f].fill(w, np.ascontiguousarray(np.broadcast_to(hv[:1], (len(w),) + hv.shape[1:]))))
                 for f in (0, 1) for w in [_dense_windows(clips, halves[f])]]
        w, ft = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        frames = np.where(hv[0].any(axis=1))[0]
        lo, hi = int(frames.min()), int(frames.max()) + 1
        r_tr = (split(w)[0] - split(ft)[0])[:, lo:hi] * hv[0, lo:hi, :, None]
        base = float(_per_window(fv, val, hv).mean())
        ratios = _corrections(fv, base, val, hv, ft, r_tr, lo, hi, (5, 10, 20), (10, 30, 100), (0.5, 1.0))
        best = min(ratios, key=ratios.get)
        rows.append({"kind": kind, "joints": joints, "base_cm": base,
                     "train_windows": int(len(w)), "ratios": ratios, "best": best, "best_ratio": ratios[best],
                     "s": round(time.perf_counter() - t0, 1)})
        print(cell, rows[-1]["base_cm"], best, ratios[best], rows[-1]["s"], "s", flush=True)
    save_json(Path(a.out), {"command": " ".join(["python", *sys.argv]), "baseline": a.baseline, "split": "val",
                            "every": a.every, "seed": a.seed, "windows": int(len(val)), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
