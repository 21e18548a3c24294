"""The joint Gaussian's fill: the sparse solve per take (`fill`) against the dense field of a take
length built once (`fill_dense`, GapFlow's base), on validation windows under random training
masks (`masks.training_mask`), in one process on the same inputs.

    python benchmarks/bench_joint_gaussian.py --data prepared/bandai --windows 32

The start's arrays come from a fit on the training split (`reconstruction.JOINT_START`).  Printed:
seconds of each (the dense field's one-off build apart), their largest difference; last line JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from graphmoglow.data import load_prepared
from graphmoglow.masks import training_mask
from graphmoglow.precision import cpu_name
from graphmoglow.reconstruction import JOINT_START, fit_baseline, parse_start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--windows", type=int, default=32)
    a = p.parse_args()
    data = load_prepared(a.data)
    name, kw = parse_start(JOINT_START)
    filler = fit_baseline(name, data.clips("train"), kw)
    w = data.windows("val")[: a.windows]
    rng = np.random.default_rng(0)
    hidden = np.stack([training_mask(rng, w.shape[1], data.skeleton) for _ in range(len(w))])
    t0 = time.perf_counter()
    filler.dense_field(w.shape[1])
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    dense = filler.fill_dense(w, hidden)
    dense_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sparse = filler.fill(w, hidden)
    sparse_s = time.perf_counter() - t0
    out = {"cpu": cpu_name(), "windows": len(w), "field_build_s": round(build, 2), "dense_s": round(dense_s, 3),
           "sparse_s": round(sparse_s, 3), "ratio": round(sparse_s / dense_s, 1),
           "max_diff_cm": float(np.abs(dense - sparse).max())}
    print(f"field {build:.1f} s once; dense {dense_s:.3f} s, sparse {sparse_s:.3f} s ({out['ratio']}x); "
          f"largest difference {out['max_diff_cm']:.2g} cm")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
