"""Choose `map`'s out-of-content guard (issue 22) from `out_of_content.py --map --details` runs.

For an MG trained without one content (``train --set exclude=TEXT``): the per-window errors of
the joint Gaussian (``map``'s start) and of ``map`` on the left-out content and on the kept
clips' validation windows (two ``--details`` files), and each window's typicality
(`reconstruction.guard.typicality`, on the take as the joint Gaussian fills it).  The reference
is `guard.validation_reference` on all the kept clips' validation windows (paper-protocol masks,
every marker set pooled), as shipping computes it.  For every quantile of `guard.QUANTILES`: where the guard fires,
the window keeps the Gaussian's fill; printed per setting, out of content and in content:
map / JG and guarded / JG, and how often it fired.

    python experiments/choose_guard.py --data prepared/bandai --exclude elderly \
        --checkpoint out/ooc/mg_no_elderly/best.pt --ooc out/ooc/elderly.npz --in out/ooc/elderly_in.npz \
        --every 2 --out docs/results/guard_elderly.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import load_study, windows_of  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.guard import QUANTILES, guard_fires, typicality, validation_reference  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--exclude", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--ooc", required=True, help="details npz of the left-out content")
    ap.add_argument("--in", dest="inc", required=True, help="details npz of the kept clips' validation windows")
    ap.add_argument("--every", type=int, default=2, help="every k-th window of the left-out content, as filled")
    ap.add_argument("--every-in", type=int, help="every k-th validation window, as filled (default: --every)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    data, model, jg = load_study(a.data, a.exclude, a.checkpoint)
    sets = {}
    for label, path, inside in (("out of content", a.ooc, False), ("in content", a.inc, True)):
        det = np.load(path)
        w = windows_of(data, a.exclude, inside, (a.every_in or a.every) if inside else a.every)
        for key in sorted({k.rsplit("/", 1)[0] for k in det.files}):
            kind, joints = key.split("/")
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
            tau = typicality(model, jg.fill(w, hidden), hidden)
            sets[(label, key)] = {"tau": tau, "hidden": hidden, "jg": det[f"{key}/jg_error"], "map": det[f"{key}/map_error"]}
    reference = validation_reference(model, windows_of(data, a.exclude, True, 1), data.skeleton, data.fps, jg)
    rows = []
    for q in (0.0,) + QUANTILES:
        for (label, key), s in sets.items():
            fires = guard_fires(s["tau"], reference, q) if q else np.zeros(len(s["tau"]), bool)
            guarded = np.where(fires, s["jg"], s["map"])
            rows.append({"quantile": q, "windows": label, "setting": key, "jg_cm": float(s["jg"].mean()),
                         "map_cm": float(s["map"].mean()), "guarded_cm": float(guarded.mean()),
                         "fired": float(fires.mean()), "n": int(len(fires))})
    print(f"reference (in-content validation, paper masks): {reference}")
    print("| quantile | windows | setting | JG cm | map / JG | guarded / JG | fired |\n|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['quantile']:g} | {r['windows']} | {r['setting']} | {r['jg_cm']:.3f} | {r['map_cm'] / r['jg_cm']:.3f} | "
              f"{r['guarded_cm'] / r['jg_cm']:.3f} | {100 * r['fired']:.0f} % |")
    tau_summary = {f"{lab}/{k}": [float(np.nanmedian(s["tau"])), float(np.nanquantile(s["tau"], 0.1))]
                   for (lab, k), s in sets.items()}
    save_json(Path(a.out), {"command": " ".join(["python", *sys.argv]), "exclude": a.exclude, "reference": reference,
                            "typicality_median_q10": tau_summary, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
