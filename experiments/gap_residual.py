"""Round 24: what a Gaussian fill of a gap inside a take gets wrong -- per joint, and how smooth.

For the right arm's and the left leg's centred 0.5- and 1-s gaps (every validation window, seed-1
masks, `masks.protocol_mask`), the residual (fill - truth) of the joint Gaussian and of the style
mixture the shipped MG carries (`map`'s start): the mean error of each hidden joint (cm), and the
share of the residual's energy (sum of squares over the gap's frames) that a constant offset per
window and joint explains, and that a constant plus a linear trend over the gap explains.  A
residual of frame-to-frame jitter would put little energy in either; a smooth excursion the fill
misses puts most of it there.  Writes JSON (and prints a line per setting).

    OMP_NUM_THREADS=1 python experiments/gap_residual.py --data prepared/bandai \
        --out docs/results/gap_residual_val_round24.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from graphmoglow.atomic import save_json
from graphmoglow.checkpoint import load_checkpoint
from graphmoglow.data import load_prepared
from graphmoglow.features import split
from graphmoglow.masks import protocol_mask
from graphmoglow.reconstruction.starts import baseline_from_carried, fit_baseline


def residual_shares(res: np.ndarray) -> tuple[float, float]:
    """(share of the energy of `res` (N, G, J, 3) in a constant offset per window and joint,
    share in a constant plus a linear trend over the G frames)."""
    g = res.shape[1]
    t = np.arange(g) - (g - 1) / 2
    const = res.mean(axis=1, keepdims=True)
    slope = (res * t[None, :, None, None]).sum(axis=1, keepdims=True) / max((t**2).sum(), 1e-12)
    total = (res**2).sum()
    e_const = g * (const**2).sum()
    e_trend = ((slope * t[None, :, None, None]) ** 2).sum()  # orthogonal to the constant (t centred)
    return float(e_const / total), float((e_const + e_trend) / total)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="mg-bandai2")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    val = data.windows("val").astype(np.float64)
    _, info = load_checkpoint(a.model)
    fills = {"joint_gaussian": fit_baseline("joint_gaussian", data.clips("train")),
             "style_mixture": baseline_from_carried(info["map_start"])}
    names = list(data.skeleton.names)
    result = {"command": " ".join(["python", *sys.argv]), "split": "val", "windows": int(len(val)), "rows": []}
    for kind in ("gap0.5", "gap1"):
        for joints in ("right_arm", "left_leg"):
            hidden = protocol_mask(joints, data.skeleton, len(val), val.shape[1], 10, kind, data.fps, 1)
            cols = np.flatnonzero(hidden[0].any(axis=0))
            frames = np.flatnonzero(hidden[0].any(axis=1))
            assert (hidden == hidden[:1]).all()  # one centred gap, the same in every window
            for name, filler in fills.items():
                res = (split(filler.fill(val, hidden))[0] - split(val)[0])[:, frames][:, :, cols]
                err = np.linalg.norm(res, axis=-1)
                const, trend = residual_shares(res)
                row = {"kind": kind, "joints": joints, "fill": name, "error_cm": float(err.mean()),
                       "per_joint_cm": {names[c]: float(e) for c, e in zip(cols, err.mean(axis=(0, 1)))},
                       "share_constant": const, "share_constant_linear": trend}
                result["rows"].append(row)
                print(json.dumps(row), flush=True)
    save_json(Path(a.out), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
