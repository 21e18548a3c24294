"""Issue 21: takes of other skeletons (CMU cgspeed / ASF, iClone) filled by the shipped Bandai model.

Each take of ``../shared/data/cmu_locomotion`` (read by role in the model's skeleton, as
``reconstruct`` reads it) has a marker set hidden over a gap centred in the take; the fill runs
through ``reconstruct``'s own path (`job.reconstruct_file`: the per-bone retarget, the fill, the
way back) and is scored against the take's own truth in the take's proportions.  Fills:

* ``cubic``: cubic interpolation of the take itself (no model, no retarget);
* ``joint_gaussian``: the start the checkpoint carries, through the retarget (``map`` at 0 steps);
* ``map``: the default procedure with the out-of-content guard off (what the flow itself does);
* ``default``: ``reconstruct``'s default (guarded: a take the model finds unfamiliar keeps the start).

    python experiments/other_skeletons.py --checkpoint mg-bandai2 --out docs/results/other_skeletons.json
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from graphmoglow.atomic import save_json
from graphmoglow.errors import GraphMoGlowError
from graphmoglow.io.sequence import load_sequence
from graphmoglow.metrics.errors import hidden_marker_error
from graphmoglow.reconstruction import fit_baseline
from graphmoglow.reconstruction.job import ReconstructConfig, reconstruct_file

FILLS = {"joint_gaussian": ["steps=0"], "map": ["guard=0"], "default": []}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="mg-bandai2")
    ap.add_argument("--root", default="../shared/data/cmu_locomotion")
    ap.add_argument("--masks", default="right_arm,left_leg")
    ap.add_argument("--gap-s", type=float, default=0.5, help="gap length (s), centred in the take")
    ap.add_argument("--fills", default="cubic,joint_gaussian,map,default")
    ap.add_argument("--limit", type=int, default=0, help="at most this many takes per folder (0 = all)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    takes = []
    for folder in sorted(p for p in Path(a.root).iterdir() if p.is_dir()):
        files = sorted(folder.glob("*.bvh"))
        takes += files[: a.limit] if a.limit else files
    rows = []
    tmp = Path(tempfile.mkdtemp())
    for take in takes:
        for mask in a.masks.split(","):
            row = {"take": f"{take.parent.name}/{take.name}", "mask": mask}
            for fill in a.fills.split(","):
                if fill == "cubic":
                    continue
                cfg = ReconstructConfig(checkpoint=a.checkpoint, input=str(take), out=str(tmp / "f.npz"), mask=mask,
                                        gaps="centre", procedure="map", map_set=FILLS[fill])
                try:
                    cfg = _with_gap(cfg, take, a.gap_s)
                    t0 = time.perf_counter()
                    seq = load_sequence(reconstruct_file(cfg))
                except GraphMoGlowError as e:
                    row[fill] = {"refused": str(e)}
                    continue
                row[fill] = {"error_cm": float(seq.header["hidden_marker_error_cm"]), "wall_s": time.perf_counter() - t0,
                             "guard_fired": bool((seq.header.get("ood_guard") or {}).get("fired"))}
                row["frames"], row["retarget"] = int(seq.clips.shape[1]), seq.header.get("retarget")
                if "cubic" in a.fills and "cubic" not in row:  # the same hidden entries, in the take's own space
                    truth = seq.ground_truth
                    filled = fit_baseline("cubic", [truth[0]]).fill(truth, seq.hidden)
                    row["cubic"] = {"error_cm": float(hidden_marker_error(filled, truth, seq.hidden)["mean_cm"])}
            print(row["take"], mask, {k: (v.get("error_cm") if isinstance(v, dict) else v) for k, v in row.items()
                                      if k in FILLS or k == "cubic"}, flush=True)
            rows.append(row)
            save_json(Path(a.out), {"checkpoint": a.checkpoint, "gap_s": a.gap_s, "rows": rows, "summary": summary(rows)})
    print(summary(rows))
    return 0


def _with_gap(cfg: ReconstructConfig, take: Path, gap_s: float) -> ReconstructConfig:
    """The gap `gap_s` long, centred in the take (its length read as reconstruct reads it)."""
    from dataclasses import replace

    from graphmoglow.gapflow_io import load_model
    from graphmoglow.reconstruction.job import read_input
    from graphmoglow.skeleton import Skeleton

    _, info = load_model(cfg.checkpoint)
    fps = float(info["data"]["fps"])
    clips, *_ = read_input(take, Skeleton.from_dict(info["skeleton"]), fps)
    t_len, n = clips.shape[1], max(1, round(gap_s * fps))
    a = max(0, (t_len - n) // 2)
    return replace(cfg, gaps=f"{a}:{min(t_len, a + n)}")


def summary(rows: list[dict]) -> dict:
    """Mean error per fill and mask over the takes every fill filled."""
    out = {}
    for mask in sorted({r["mask"] for r in rows}):
        mine = [r for r in rows if r["mask"] == mask]
        fills = [f for f in ("cubic", *FILLS) if any(f in r for r in mine)]
        ok = [r for r in mine if all("error_cm" in r.get(f, {}) for f in fills)]
        out[mask] = {"takes": len(ok), "refused": len(mine) - len(ok),
                     **{f: round(float(np.mean([r[f]["error_cm"] for r in ok])), 3) if ok else None for f in fills}}
    return out


if __name__ == "__main__":
    sys.exit(main())
