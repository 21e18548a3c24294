"""How often `map`'s out-of-content guard fires, without running `map` (forward passes only).

For an MG trained without one content (``train --set exclude=TEXT``): its guard reference
(`guard.validation_reference` on the kept clips' validation windows), then, per marker set and
gap kind, the share of windows whose typicality falls below `chosen.GUARD_QUANTILE` -- on the
left-out clips' training windows and on the kept clips' validation windows.  Used in round 10
for the interior 1-s gaps, where `map` itself was too slow to run on every setting.

    python experiments/guard_fire_rate.py --data prepared/bandai --exclude elderly \
        --checkpoint out/ooc/mg_no_elderly/best.pt --kinds gap1 --every 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import JOINTS  # noqa: E402
from out_of_content import load_study, windows_of  # noqa: E402

from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.reconstruction.chosen import GUARD_QUANTILE  # noqa: E402
from graphmoglow.reconstruction.guard import guard_fires, typicality, validation_reference  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--exclude", required=True)
    ap.add_argument("--checkpoint", required=True, help="the flow trained with train.exclude")
    ap.add_argument("--kinds", default="gap1")
    ap.add_argument("--every", type=int, default=2)
    a = ap.parse_args()
    data, model, jg = load_study(a.data, a.exclude, a.checkpoint)
    reference = validation_reference(model, windows_of(data, a.exclude, True, 1), data.skeleton, data.fps, jg)
    rows = []
    for inside in (False, True):
        w = windows_of(data, a.exclude, inside, a.every)
        for kind in a.kinds.split(","):
            for joints in JOINTS:
                hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
                fires = guard_fires(typicality(model, jg.fill(w, hidden), hidden), reference, GUARD_QUANTILE)
                rows.append({"windows": "in content" if inside else "out of content", "kind": kind, "joints": joints,
                             "n": int(len(w)), "fired": round(float(fires.mean()), 4)})
                print(json.dumps(rows[-1]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
