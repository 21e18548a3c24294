"""The GapFlow fill's settings, chosen on the validation split: the estimate (the mean of the draws,
or the mean head), draws averaged, the latent temperature, the bone fit afterwards
(`reconstruction.bone_fit`), and a blend with the joint Gaussian's fill (weight w_jg).  Every setting of the
gap table (the paper protocol, centred gaps of 0.25 / 0.5 / 1 / 2 s, random dropouts; right arm,
left leg, both, 4 random; `masks.protocol_mask`, seed-1 masks), scored by `gap_table.score`; the
chosen values go to `reconstruction.chosen` (GAP_SAMPLES, GAP_BONE_FIT) by hand, with this
script's command as their provenance.

    python experiments/choose_gap.py --data prepared/bandai --checkpoint out/gap/main/best.pt \
        --jg-cache out/gap/jg_val_seed1.npz --out docs/results/choose_gap_val.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import JOINTS, KINDS, score  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.gapflow_io import load_gapflow  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.chosen import JOINT_START  # noqa: E402
from graphmoglow.reconstruction import fit_baseline, parse_start  # noqa: E402
from graphmoglow.reconstruction.bone_fit import fit_bones  # noqa: E402
from graphmoglow.reconstruction.gapfill import gap_fill  # noqa: E402

#: (name, estimate, samples, temperature, bone fit, weight of the joint Gaussian's fill in a blend)
VARIANTS = (("draws16", "draws", 16, 1.0, False, 0.0), ("draws32", "draws", 32, 1.0, False, 0.0),
            ("z0", "draws", 1, 0.0, False, 0.0), ("head", "head", 4, 1.0, False, 0.0),
            ("head+bones", "head", 4, 1.0, True, 0.0), ("draws16+bones", "draws", 16, 1.0, True, 0.0),
            ("head.7+jg.3", "head", 4, 1.0, False, 0.3), ("head.5+jg.5", "head", 4, 1.0, False, 0.5),
            ("head.5+jg.5+bones", "head", 4, 1.0, True, 0.5), ("jg", "head", 1, 1.0, False, 1.0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--split", default="val", choices=["val", "test"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--variants", default=",".join(v[0] for v in VARIANTS))
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--jg-cache", help="npz of the joint Gaussian's fills of these settings: read if it exists, else written")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data = load_prepared(a.data)
    skel, fps = data.skeleton, data.fps
    truth = data.windows(a.split).astype(np.float32)
    model, info = load_gapflow(a.checkpoint)
    model.set_bf16(False)
    rows = []
    chosen = [v for v in VARIANTS if v[0] in a.variants.split(",")]
    cache = dict(np.load(a.jg_cache)) if a.jg_cache and Path(a.jg_cache).exists() else {}
    jg = None
    for kind in a.kinds.split(","):
        for joints in JOINTS:
            hidden = protocol_mask(joints, skel, len(truth), truth.shape[1], 10, kind, fps, a.seed)
            key = f"{kind}|{joints}"
            if any(v[5] > 0 for v in chosen) and key not in cache:
                if jg is None:
                    name, kw = parse_start(JOINT_START)
                    jg = fit_baseline(name, data.clips("train"), kw)
                cache[key] = jg.fill(truth, hidden)
                if a.jg_cache:
                    np.savez(a.jg_cache, **cache)
            for name, estimate, samples, temp, bones, w_jg in chosen:
                t0 = time.perf_counter()
                filled, _ = gap_fill(model, truth, hidden, samples=samples, seed=a.seed, temperature=temp,
                                     bones=False, estimate=estimate)
                if w_jg > 0:
                    filled = (1 - w_jg) * filled + w_jg * cache[key]
                if bones:
                    filled = fit_bones(filled, hidden, skel)
                r = {"kind": kind, "joints": joints, "variant": name, **score(filled, truth, hidden, skel, fps),
                     "wall_s": round(time.perf_counter() - t0, 2)}
                rows.append(r)
                print(json.dumps(r), flush=True)
    meta = {"command": " ".join(["python", *sys.argv]), "checkpoint": a.checkpoint, "step": info.get("step"),
            "split": a.split, "seed": a.seed, "n_windows": len(truth), "torch_threads": torch.get_num_threads(),
            "rows": rows}
    save_json(Path(a.out), meta)
    names = [v[0] for v in chosen]
    print("| setting | " + " | ".join(names) + " |\n|---|" + "---|" * len(names))
    for kind in a.kinds.split(","):
        for joints in JOINTS:
            cell = {r["variant"]: r for r in rows if r["kind"] == kind and r["joints"] == joints}
            print(f"| {joints}, {kind} | " + " | ".join(f"{cell[n]['error_cm']:.3f} / {cell[n]['bone_rmse_cm']:.3f}"
                                                      for n in names) + " |")
    for n in names:
        print(n, "mean error", round(float(np.mean([r["error_cm"] for r in rows if r["variant"] == n])), 4))
    return 0


if __name__ == "__main__":
    sys.exit(main())
