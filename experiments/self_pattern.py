"""Round 27: does the take's own gait cycle predict the arm in its gap?  A self-donor pattern fill.

Capture software's pattern fill copies a correlated donor marker across a gap.  In locomotion the
best donor of a hidden arm may be the same arm one gait cycle earlier or later.  Per take: the
period L (12-32 frames) is the lag at which the observed joints (all but the hidden ones) are
most alike, frame t against t + L; each hidden frame t gets the mean of the arm at t - L and
t + L where observed, plus the linear blend of the donor's offsets from the truth at the gap's
two observed ends (the pattern fill's correction).  Scored against `map`'s default fill and
blended with it (fill + a (self - fill)), on round 26's saved validation fills (every 3rd window,
seed-1 masks; the default fill = the gated experts' `map`).  Also a check of `map`'s step length
on the same fills: start + (1 + b)(fill - start) against the fill.

    python experiments/self_pattern.py --fills out/r26/fills --out docs/results/self_pattern_val_round27.json

`--fills` is the folder `experiments/expert_gate.py --fills` writes (round 26).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.features import split  # noqa: E402

LAGS = range(12, 33)


def gait_lag(pose: np.ndarray, hidden_joints: np.ndarray) -> int:
    """The lag (frames) at which the observed joints of `pose` (T, M, 3) repeat best."""
    body = pose[:, ~hidden_joints].reshape(len(pose), -1)
    return min(LAGS, key=lambda lag: float(np.linalg.norm(body[:-lag] - body[lag:], axis=1).mean()))


def self_pattern(take: np.ndarray, hidden: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, int]:
    """`take` (T, D) with its hidden joints' gap frames filled from themselves one gait cycle away
    (frames no donor reaches keep `fallback`'s values); and the lag used."""
    pose = split(take)[0]
    t_len = len(pose)
    gap_frames, joints = hidden.any(axis=1), hidden.any(axis=0)
    lag = gait_lag(pose, joints)

    def donor(t: int) -> np.ndarray | None:
        vals = [pose[u, joints] for u in (t - lag, t + lag) if 0 <= u < t_len and not gap_frames[u]]
        return np.mean(vals, axis=0) if vals else None

    out = fallback.copy()
    filled = split(out)[0]
    g = np.flatnonzero(gap_frames)
    a, b = g[0] - 1, g[-1] + 1
    da = donor(a) if a >= 0 else None
    db = donor(b) if b < t_len else None
    off_a = pose[a, joints] - da if da is not None else None
    off_b = pose[b, joints] - db if db is not None else None
    off_a, off_b = (off_a if off_a is not None else off_b), (off_b if off_b is not None else off_a)
    for t in g:
        d = donor(t)
        if d is None or off_a is None:
            continue
        f = (t - a) / (b - a)
        filled[t, joints] = d + off_a * (1 - f) + off_b * f
    return out, lag


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="prepared/bandai")
    ap.add_argument("--fills", default="out/r26/fills")
    ap.add_argument("--kinds", default="gap0.5,gap1")
    ap.add_argument("--joints", default="right_arm,left_leg")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    truth = load_prepared(a.data).windows("val").astype(np.float64)[::3]
    result = {"command": " ".join(["python", *sys.argv]), "split": "val", "every": 3,
              "windows": int(len(truth)), "rows": []}
    for kind, joints in ((k, j) for k in a.kinds.split(",") for j in a.joints.split(",")):
        z = np.load(Path(a.fills) / f"val_{kind}_{joints}_s1.npz")
        hidden, default, start = z["hidden"], z["fill_right"].astype(np.float64), z["start"].astype(np.float64)
        pairs = [self_pattern(truth[i], hidden[i], default[i]) for i in range(len(truth))]
        own = np.stack([p[0] for p in pairs])
        err = float(_per_window(default, truth, hidden).mean())
        row = {"kind": kind, "joints": joints, "start_cm": float(_per_window(start, truth, hidden).mean()), "default_cm": err,
               "self_pattern_cm": float(_per_window(own, truth, hidden).mean()),
               "lags": np.bincount([p[1] for p in pairs], minlength=max(LAGS) + 1)[min(LAGS):].tolist(),
               "blend_over_default": {f"{al:g}": round(float(_per_window(default + al * (own - default), truth,
                                                                            hidden).mean()) / err, 4)
                                      for al in (0.1, 0.2, 0.3, 0.5)},
               "step_over_default": {f"{b:+g}": round(float(_per_window(start + (1 + b) * (default - start), truth,
                                                                         hidden).mean()) / err, 4)
                                     for b in (-0.3, -0.1, 0.2, 0.5, 1.0)}}
        result["rows"].append(row)
        print(json.dumps(row), flush=True)
    save_json(Path(a.out), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
