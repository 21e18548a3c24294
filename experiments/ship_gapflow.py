"""Ship a GapFlow run as `models/gapflow-bandai2.pt`: its ``best.pt`` (the step with the lowest
validation error, `gap_train`), the networks' weights in bfloat16 (`gapflow_io.export_gapflow`),
the training split's bone lengths (for takes of other skeletons, `retarget`), and the data's
fps.  Then the validation error of the shipped file against the run's (the bf16 rounding's
cost).  Last line: JSON.

    python experiments/ship_gapflow.py --data prepared/bandai out/gap/main
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from graphmoglow.data import load_prepared
from graphmoglow.gap_train import validation_errors, validation_set
from graphmoglow.gapflow_io import export_gapflow, load_gapflow
from graphmoglow.metrics.bones import reference_lengths
from graphmoglow.precision import cpu_name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a train-gap run folder")
    ap.add_argument("--data", required=True, help="the prepared folder the run was trained on")
    ap.add_argument("--out", default="models/gapflow-bandai2.pt")
    a = ap.parse_args()
    data = load_prepared(a.data)
    bones = reference_lengths(data.clips("train"), data.skeleton).tolist()
    src = Path(a.run) / "best.pt"
    _, info = load_gapflow(src)
    written = export_gapflow(src, a.out, {"data": {**(info.get("data") or {}), "fps": data.fps, "bone_length_cm": bones},
                                         "licence": "trained on Bandai-Namco-Research-Motiondataset-2, CC BY-NC 4.0"})
    settings = validation_set(data)
    errors = {}
    for name, path in (("run", src), ("shipped", a.out)):
        model, _ = load_gapflow(path)
        model.set_bf16(False)
        errors[name] = validation_errors(model, settings, 8)["mean"]
    out = {**written, "mb": round(written["bytes"] / 2**20, 2), "val_error_cm": errors, "cpu": cpu_name()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
