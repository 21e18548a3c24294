"""How often `map`'s out-of-content guard fires, without running `map` (forward passes only).

For an MG trained without one content (``train --set exclude=TEXT``): its guard reference
(`guard.validation_reference` on the kept clips' validation windows), then, per marker set and
gap kind, the share of windows whose typicality falls below `chosen.GUARD_QUANTILE` -- on the
left-out clips' training windows and on the kept clips' validation windows.  Used in round 10
for the interior 1-s gaps, where `map` itself was too slow to run on every setting; in round 14
for random dropouts, comparing the typicality rules (`guard.SCORED`) under one reference each.

    python experiments/guard_fire_rate.py --data prepared/bandai --exclude elderly \
        --checkpoint out/ooc/mg_no_elderly/best.pt --kinds gap1 --every 2
    python experiments/guard_fire_rate.py --data prepared/bandai --exclude elderly \
        --checkpoint out/ooc/mg_no_elderly/best.pt --kinds paper,gap1,random:0.02:10 \
        --out docs/results/guard_rules_elderly_round14.json
    python experiments/guard_fire_rate.py --data prepared/bandai --checkpoint mg-bandai2 \
        --kinds paper,gap0.5,gap1,random:0.02:10 --out docs/results/guard_rules_shipped_val_round14.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import JOINTS  # noqa: E402
from out_of_content import load_study, windows_of  # noqa: E402

from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.checkpoint import load_checkpoint  # noqa: E402
from graphmoglow.data import load_prepared  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.chosen import GUARD_QUANTILE  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried  # noqa: E402
from graphmoglow.reconstruction.guard import SCORED, guard_fires, typicality, validation_reference  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--exclude", help="the content the checkpoint was trained without (none: a shipped model, its "
                    "carried start, the validation windows only)")
    ap.add_argument("--checkpoint", required=True, help="the flow trained with train.exclude")
    ap.add_argument("--kinds", default="gap1")
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--every-in", type=int, default=1, help="every k-th in-content validation window")
    ap.add_argument("--scored", default=",".join(SCORED), help="typicality rules to compare (guard.SCORED)")
    ap.add_argument("--out", help="JSON of the rows")
    a = ap.parse_args()
    if a.exclude:
        data, model, jg = load_study(a.data, a.exclude, a.checkpoint)
        windows = {inside: windows_of(data, a.exclude, inside, a.every_in if inside else a.every) for inside in (False, True)}
        reference_windows = windows_of(data, a.exclude, True, 1)
    else:  # a shipped model: the start it carries, every validation window in content
        (model, jg, _), data = shipped(a.checkpoint), load_prepared(a.data)
        reference_windows = data.windows("val").astype(np.float32)
        windows = {True: reference_windows[:: a.every_in]}
    rules = a.scored.split(",")
    references = {r: validation_reference(model, reference_windows, data.skeleton, data.fps, jg, r) for r in rules}
    rows = []
    for inside, w in windows.items():
        for kind in a.kinds.split(","):
            for joints in JOINTS:
                hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
                start = jg.fill(w, hidden)
                for rule in rules:
                    tau = typicality(model, start, hidden, scored=rule)
                    fires = guard_fires(tau, references[rule], GUARD_QUANTILE)
                    rows.append({"windows": "in content" if inside else "out of content", "kind": kind,
                                 "joints": joints, "scored": rule, "n": int(len(w)), "fired": round(float(fires.mean()), 4),
                                 "unjudged": int(np.isnan(tau).sum())})
                    print(json.dumps(rows[-1]), flush=True)
    if a.out:
        save_json(Path(a.out), {"command": " ".join(["python", *sys.argv]), "quantile": GUARD_QUANTILE,
                                "references": references, "rows": rows})
    return 0


def shipped(name: str):
    """(the flow in fp32 and eval mode, the start its file carries, its info) -- one read of the file."""
    model, info = load_checkpoint(name)
    model.set_bf16(False)
    model.eval()
    return model, baseline_from_carried(info["map_start"]), info


if __name__ == "__main__":
    sys.exit(main())
