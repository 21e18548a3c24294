"""Round 20: which component ``style_gaussian`` fills each window with, against the window's own
style, and its fill's error against an earlier run's (a check that a change of the scoring rule
left the picks, and so the fills and every table built on them, unchanged).

For every setting of an earlier run's JSON -- experiments/style_start.py's (``style_start_cm``) or
gap_table.py's (the ``style_gaussian`` rows) -- the windows are refilled with the current
``style_gaussian`` (fitted on the training split, chosen margin and floor) under the same masks,
and printed: the windows filled by their own style, by another style, by component 0, and the
error now and then (cm).  The last line is JSON (also written to --out).

    OMP_NUM_THREADS=1 python experiments/style_picks.py --data prepared/bandai \
        --run docs/results/gap_table_shipped_test.json --out out/r20/picks_test.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import score  # noqa: E402
from out_of_content import _per_window  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.baselines import clip_groups  # noqa: E402
from graphmoglow.reconstruction.starts import fit_baseline  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--run", required=True, help="an earlier style_start.py or gap_table.py JSON")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    run = json.loads(Path(a.run).read_text())
    table = "n_windows" in run  # gap_table.py's form
    split, every, seed = (run["split"], run["every"], run["seed"]) if table else (run["split"], 3, 1)
    if table:
        cells = [(r["kind"], r["joints"], r["error_cm"]) for r in run["rows"] if r["method"] == "style_gaussian"]
    else:
        cells = [(r["kind"], r["joints"], r["style_start_cm"]) for r in run["rows"]]
    w = data.windows(split).astype(np.float32)[::every]
    s = data.split(split)
    own = clip_groups([str(s["clip_names"][c]) for c in s["window_clip"][::every]])
    filler = fit_baseline("style_gaussian", data.clips("train"), names=data.clip_names("train"))
    groups = ["all", *filler.groups]
    out = {"command": " ".join(["python", *sys.argv]), "margin": filler.margin, "floor": filler.floor, "rows": []}
    for kind, joints, before in cells:
        hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], 10, kind, data.fps, seed)
        filled = filler.fill(w, hidden)
        now = score(filled, w, hidden, data.skeleton, data.fps)["error_cm"] if table else \
            float(_per_window(filled, w, hidden).mean())
        picked = [groups[k] for k in filler.last_choice]
        row = {"kind": kind, "joints": joints, "own": sum(p == o for p, o in zip(picked, own)),
               "other": sum(p not in (o, "all") for p, o in zip(picked, own)), "all": picked.count("all"),
               "error_cm_now": now, "error_cm_before": before}
        out["rows"].append(row)
        print(json.dumps(row), flush=True)
    save_json(Path(a.out), out)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
