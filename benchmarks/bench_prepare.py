"""Time ``graphmoglow prepare`` on a folder of motion files and report its key figures.

Usage: ``python benchmarks/bench_prepare.py SOURCE... [--out DIR] [--workers N] [--window W]``
(default out: a temporary folder, removed afterwards).  Prints wall time, the read phase,
the peak resident memory of this process and of its reader workers (getrusage), windows and
minutes per split, the world round-trip error and the worst within-clip bone-length CV.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

from graphmoglow.prepare import PrepareConfig, prepare


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sources", nargs="+")
    p.add_argument("--out", default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--window", type=int, default=80)
    args = p.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_prepare_")) / "prep"
    t0 = time.perf_counter()
    meta = prepare(PrepareConfig(sources=args.sources, out=str(out), workers=args.workers, window=args.window))
    wall = time.perf_counter() - t0
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"wall {wall:.2f} s (read+FK {meta['timing_s']['read']:.2f} s), workers {args.workers}")
    print(f"peak RSS: main {own:.0f} MiB, largest worker {kids:.0f} MiB")
    for s, c in meta["counts"].items():
        print(f"{s:5s}: {c['clips']} clips, {c['windows']} windows, {c['frames']} frames, {c['minutes']:.2f} min")
    print(f"short clips {meta['short_clips']['count']}; round-trip max {meta['checks']['roundtrip_error_cm_max']:.2e} cm; "
          f"bone CV max {meta['checks']['bone_length_cv_max']:.2e}")
    if not args.out:
        shutil.rmtree(out.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
