"""The out-of-content study (issue 22): fill motion whose content the model never saw.

A GapFlow trained with ``train-gap --exclude TEXT`` (no training or validation clip whose name
contains TEXT) and the joint Gaussian fitted on the same reduced training split both fill the
windows of the left-out clips of the *training* split (motion neither saw; the test split stays
untouched).  Settings: the paper protocol and centred 0.5 / 1 s gaps x right arm, left leg,
both, 4 random (`masks.protocol_mask`, seed 1), scored by `gap_table.score`.  The same table
for the model trained on everything (``--full``) shows what leaving the content out cost.

    python experiments/out_of_content.py --data prepared/bandai --exclude elderly \
        --checkpoint out/gap/no_elderly/best.pt --full out/gap/main/best.pt \
        --out docs/results/out_of_content.json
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
from graphmoglow.gap_train import kept_clips  # noqa: E402
from graphmoglow.gapflow_io import load_gapflow  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction import MAP_START, fit_baseline, parse_start  # noqa: E402
from graphmoglow.reconstruction.gapfill import gap_fill  # noqa: E402

KINDS = ("paper", "gap0.5", "gap1")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--exclude", required=True, help="the text the left-out clips' names contain")
    ap.add_argument("--checkpoint", required=True, help="GapFlow trained with --exclude")
    ap.add_argument("--full", help="GapFlow trained on every clip, for comparison")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    skel, fps = data.skeleton, data.fps
    s = data.split("train")
    left_out = ~kept_clips(data, "train", a.exclude)  # the clips `train-gap --exclude` leaves out
    clips = data.clips("train")
    kept = [c for c, out in zip(clips, left_out) if not out]
    windows = data.windows("train")[left_out[s["window_clip"]]].astype(np.float32)
    name, kw = parse_start(MAP_START)
    jg = fit_baseline(name, kept, kw)
    fillers = {"joint_gaussian (without)": lambda w, h: jg.fill(w, h)}
    for label, path in (("gap (without)", a.checkpoint), ("gap (all clips)", a.full)):
        if path:
            model, _ = load_gapflow(path)
            model.set_bf16(False)
            fillers[label] = lambda w, h, m=model: gap_fill(m, w, h, seed=1)[0]
    rows = []
    for kind in KINDS:
        for joints in JOINTS:
            hidden = protocol_mask(joints, skel, len(windows), windows.shape[1], 10, kind, fps, 1)
            for label, fill in fillers.items():
                t0 = time.perf_counter()
                r = {"kind": kind, "joints": joints, "method": label, **score(fill(windows, hidden), windows, hidden, skel, fps),
                     "wall_s": round(time.perf_counter() - t0, 2)}
                rows.append(r)
                print(json.dumps(r), flush=True)
    meta = {"command": " ".join(["python", *sys.argv]), "exclude": a.exclude, "n_windows": len(windows),
            "n_clips_left_out": int(left_out.sum()), "rows": rows}
    save_json(Path(a.out), meta)
    labels = list(fillers)
    print("| setting | " + " | ".join(labels) + " | gap / JG |\n|---|" + "---|" * (len(labels) + 1))
    for kind in KINDS:
        for joints in JOINTS:
            cell = {r["method"]: r["error_cm"] for r in rows if r["kind"] == kind and r["joints"] == joints}
            print(f"| {joints}, {kind} | " + " | ".join(f"{cell[x]:.2f}" for x in labels)
                  + f" | {cell['gap (without)'] / cell['joint_gaussian (without)']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
