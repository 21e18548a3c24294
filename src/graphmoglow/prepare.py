"""``graphmoglow prepare`` and ``graphmoglow inspect``: motion files -> a prepared data folder.

Pipeline per source file (the paper's Section IV-A; `graphmoglow.sources` reads the files):
read (BVH via `graphmoglow.io.bvh`, MoGlow npz via `graphmoglow.io.npz`) -> pick the
skeleton preset's joints by name -> resample to the target fps by slerp of the local
rotations -> FK of the full hierarchy -> scale to cm -> `features.from_world` (root on the
ground under the hips, smoothed facing, root-local pose, controls).  Then clips are split
(by clip, seeded, optional hold-out by file-name pattern), windows are indexed
(`graphmoglow.data`), statistics are taken over the augmented training windows and
everything is written through `atomic.atomic_dir`, so a failed run leaves an existing
output folder as it was.  The folder layout is fixed in docs/FORMATS.md.  A training fraction
of 0 (``--split 0,0,1`` or ``--eval-only``) makes an evaluation-only folder: it seeds
generation and feeds reconstruction but cannot train, and its meta.json statistics are
those of its own clips (``"eval_only": true``, ``"stats_from"``).

Files are read by a small process pool (2 workers by default: parsing and FK are the cost).
A malformed file aborts the run with one line naming file and line, before anything is
written; ``--skip-bad`` skips such files with a warning instead and records them.
"""

from __future__ import annotations

import argparse
import fnmatch
from collections import Counter
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import features as F
from . import skeleton as S
from .atomic import atomic_dir
from .data import SPLITS, STD_FLOOR, SplitArrays, augmented_stats, load_prepared, split_clips, window_stride
from .errors import GraphMoGlowError
# Reading the sources (re-exported: `Clip`, `find_sources`, `read_clips` are importable from here).
from .sources import MAX_WORLD_CM, Clip, common_skeleton, find_sources, read_all, read_clips  # noqa: F401

FORMAT_VERSION = 1
MIN_WINDOW = 11  # the model conditions on 10 past frames, so a window needs at least 11

SHORT_CLIP_POLICY = (
    "clips shorter than the window give no training/validation window; they stay in the "
    "split's `frames` (full clips, used for evaluation) and are listed here"
)


@dataclass
class PrepareConfig:
    """Options of one prepare run (the CLI flags, also usable from Python).

    Arguments:
        sources: BVH / npz files or folders (searched recursively for *.bvh, *.npz).
        out: output folder (replaced as a whole on success).
        skeleton: ``auto`` or a preset name (npz inputs: ``auto`` means edinburgh21).
        fps: target frame rate.
        window: frames per window (>= 11).
        overlap: fraction of a window shared by consecutive windows, [0, 1).
        split: train, val, test fractions of the clips; a train fraction of 0 = `eval_only`.
        holdout: fnmatch pattern on the file name; matching clips go to test only.
        seed: seed of the clip shuffle.
        input_fps: frame rate of npz inputs (they do not record it).
        scale: ``auto`` (CMU ASF units recognised by leg length, else cm) or a factor to cm.
        facing_sigma_s: Gaussian smoothing of the facing direction, seconds.
        skip_bad: skip malformed files with a warning instead of aborting.
        workers: reader processes (1 = in this process).
    """

    sources: Sequence[str]
    out: str
    skeleton: str = "auto"
    fps: float = 20.0
    window: int = 80
    overlap: float = 0.5
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    holdout: str | None = None
    seed: int = 0
    input_fps: float = 20.0
    scale: str | float = "auto"
    facing_sigma_s: float = F.FACING_SIGMA_S
    skip_bad: bool = False
    workers: int = 2

    @property
    def eval_only(self) -> bool:
        """No training split: the folder only seeds generation and feeds reconstruction."""
        return self.split[0] == 0

    def check(self) -> None:
        if self.window < MIN_WINDOW:
            raise GraphMoGlowError(f"--window must be at least {MIN_WINDOW} (10 history frames + 1), got {self.window}")
        window_stride(self.window, self.overlap)
        if not self.fps > 0 or not self.input_fps > 0:
            raise GraphMoGlowError("--fps and --input-fps must be positive")
        if self.scale != "auto":
            try:
                if not float(self.scale) > 0:
                    raise ValueError
            except ValueError:
                raise GraphMoGlowError(f"--scale must be 'auto' or a positive number, got {self.scale!r}") from None




def prepare(cfg: PrepareConfig) -> dict[str, Any]:
    """Run the pipeline and write `cfg.out`; returns the summary also stored in meta.json."""
    cfg.check()
    t0 = time.perf_counter()
    files = find_sources(cfg.sources)
    clips, skipped = read_all(files, cfg)
    if not clips:
        raise GraphMoGlowError("no clips to prepare (every source was skipped)")
    skel = common_skeleton(clips)
    t_read = time.perf_counter() - t0

    keys = [Path(c.path).name for c in clips]
    assignment = split_clips(keys, cfg.split, cfg.seed, cfg.holdout)
    if cfg.holdout and not any(fnmatch.fnmatch(k, cfg.holdout) for k in keys):
        raise GraphMoGlowError(f"--holdout {cfg.holdout!r} matches no source file name")
    arrays = {
        s: SplitArrays.build(
            [clips[i].features for i in idx], [clips[i].name for i in idx], [clips[i].origin for i in idx],
            cfg.window, cfg.overlap,
        )
        for s, idx in assignment.items()
    }
    if cfg.eval_only:  # nothing to train on: statistics of the evaluation clips, for reference
        used = [s for s in ("val", "test") if len(arrays[s].frames)]
        stats_from = "+".join(used)
        frames = np.concatenate([arrays[s].frames for s in used]).astype(np.float64)
        mean, std = frames.mean(0), np.maximum(frames.std(0), STD_FLOOR)
        stats_note = f"per-channel mean/std over every frame of the {stats_from} clips (no training split; not augmented)"
    else:
        stats_from = "train"
        mean, std = augmented_stats(arrays["train"].clips, skel)
        stats_note = "per-channel mean/std over the training windows plus their mirrored, time-reversed and mirrored+reversed copies"

    counts = {s: {"clips": int(len(a.clip_lengths)), "windows": int(len(a.clips)), "frames": int(a.clip_lengths.sum()),
                  "minutes": round(float(a.clip_lengths.sum()) / cfg.fps / 60.0, 3)} for s, a in arrays.items()}
    short = {s: [str(a.clip_names[i]) for i in np.flatnonzero(a.clip_lengths < cfg.window)] for s, a in arrays.items()}
    bone_cv = np.array([c.bone_std / np.maximum(c.bone_mean, 1e-9) for c in clips])
    scales = dict(Counter(f"{c.scale:g}" for c in clips))
    meta = {
        "version": FORMAT_VERSION, "skeleton": skel.to_dict(), "fps": cfg.fps, "units": "cm",
        "window": cfg.window, "overlap": cfg.overlap, "stride": window_stride(cfg.window, cfg.overlap),
        "conventions": (F.__doc__ or "").strip(), "facing_sigma_s": cfg.facing_sigma_s,
        "mean": [float(v) for v in mean], "std": [float(v) for v in std],
        "stats_from": stats_from, "stats_note": f"{stats_note}; std floored at {STD_FLOOR:g}", "eval_only": cfg.eval_only,
        "splits": {s: sorted({clips[i].path for i in idx}) for s, idx in assignment.items()},
        "split_fractions": list(cfg.split), "seed": cfg.seed, "holdout": cfg.holdout,
        "short_clips": {"count": int(sum(len(v) for v in short.values())), "policy": SHORT_CLIP_POLICY, "per_split": short},
        "counts": counts, "scale_to_cm": scales, "skipped": skipped,
        "checks": {"roundtrip_error_cm_max": float(max(c.roundtrip_cm for c in clips)),
                   "bone_length_cv_max": float(bone_cv.max())},
        "sources": [str(s) for s in cfg.sources],
    }
    with atomic_dir(cfg.out) as tmp:
        for s, a in arrays.items():
            np.savez(tmp / f"{s}.npz", **a.arrays())  # inside the temp folder: renamed as a whole
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    meta["timing_s"] = {"read": round(t_read, 2), "total": round(time.perf_counter() - t0, 2)}
    return meta


# --- inspect -----------------------------------------------------------------------------


def inspect(root: str | Path) -> dict[str, Any]:
    """Summary of a prepared folder: per split clips, windows, minutes; bones; control ranges."""
    data = load_prepared(root)
    skel = data.skeleton
    out: dict[str, Any] = {"fps": data.fps, "window": data.window, "overlap": data.meta["overlap"], "skeleton": skel.name, "splits": {}}
    lengths = []
    for s in SPLITS:
        arr = data.split(s)
        frames = arr["frames"]
        n = int(len(arr["clip_lengths"]))
        entry = {
            "clips": n,
            "windows": int(len(arr["clips"])),
            "minutes": float(arr["clip_lengths"].sum()) / data.fps / 60.0,
            "short_clips": int((arr["clip_lengths"] < data.window).sum()),
        }
        if len(frames):
            ctrl = frames[:, -3:]
            entry["control_min"] = ctrl.min(0).tolist()
            entry["control_max"] = ctrl.max(0).tolist()
        out["splits"][s] = entry
        for clip, origin in zip(data.clips(s), data.clip_origins(s)):
            w = F.to_world(clip, origin)
            lengths.append(np.linalg.norm(w[:, [c for _, c in skel.bones]] - w[:, [p for p, _ in skel.bones]], axis=-1))
    allb = np.concatenate(lengths) if lengths else np.zeros((0, len(skel.bones)))
    # CV per bone within each clip, then the worst clip: a mocap bone is rigid within a take.
    cv_clip = np.array([l.std(0) / np.maximum(l.mean(0), 1e-9) for l in lengths]) if lengths else np.zeros((0, len(skel.bones)))
    out["bones"] = [
        {
            "bone": f"{skel.names[p]}-{skel.names[c]}",
            "mean_cm": float(allb[:, k].mean()) if len(allb) else float("nan"),
            "cv_pooled": float(allb[:, k].std() / max(allb[:, k].mean(), 1e-9)) if len(allb) else float("nan"),
            "cv_within_clip_max": float(cv_clip[:, k].max()) if len(cv_clip) else float("nan"),
        }
        for k, (p, c) in enumerate(skel.bones)
    ]
    out["short_clips"] = data.meta.get("short_clips", {})
    out["checks"] = data.meta.get("checks", {})
    return out


# --- command line ------------------------------------------------------------------------


def _fractions(text: str) -> tuple[float, float, float]:
    try:
        parts = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three comma-separated fractions, got {text!r}") from None
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated fractions, got {text!r}")
    return parts  # type: ignore[return-value]


def add_prepare_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sources", nargs="+", metavar="SOURCE", help="BVH / MoGlow npz files or folders")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (replaced only on success)")
    p.add_argument("--skeleton", default="auto", help=f"auto or one of: {', '.join(S.PRESETS)}")
    p.add_argument("--fps", type=float, default=20.0, help="target frame rate (default 20)")
    p.add_argument("--window", type=int, default=80, help="frames per window, >= 11 (default 80)")
    p.add_argument("--overlap", type=float, default=0.5, help="window overlap fraction (default 0.5)")
    p.add_argument("--split", type=_fractions, default=None, help="train,val,test fractions of clips (default 0.8,0.1,0.1)")
    p.add_argument("--eval-only", action="store_true", help="every clip to test, no training split (= --split 0,0,1)")
    p.add_argument("--holdout", default=None, metavar="PATTERN", help="file-name pattern (fnmatch) kept for test only")
    p.add_argument("--seed", type=int, default=0, help="seed of the split (default 0)")
    p.add_argument("--input-fps", type=float, default=20.0, help="frame rate of npz inputs (default 20)")
    p.add_argument("--scale", default="auto", help="factor to cm, or auto (CMU ASF units detected by leg length)")
    p.add_argument("--facing-sigma", type=float, default=F.FACING_SIGMA_S, metavar="S", help="facing smoothing, seconds")
    p.add_argument("--skip-bad", action="store_true", help="skip malformed files with a warning instead of aborting")
    p.add_argument("--workers", type=int, default=2, help="reader processes (default 2)")


def prepare_command(args: argparse.Namespace) -> int:
    split = args.split or ((0.0, 0.0, 1.0) if args.eval_only else (0.8, 0.1, 0.1))
    if args.eval_only and split[0] != 0:
        raise GraphMoGlowError(f"--eval-only means no training split; it contradicts --split {','.join(f'{v:g}' for v in split)}")
    cfg = PrepareConfig(
        sources=args.sources, out=args.out, skeleton=args.skeleton, fps=args.fps, window=args.window,
        overlap=args.overlap, split=split, holdout=args.holdout, seed=args.seed, input_fps=args.input_fps,
        scale=args.scale, facing_sigma_s=args.facing_sigma, skip_bad=args.skip_bad, workers=args.workers,
    )
    meta = prepare(cfg)
    c = meta["counts"]
    print(f"prepared {args.out}: skeleton {meta['skeleton']['name']}, {meta['fps']:g} fps, window {meta['window']}, stride {meta['stride']}")
    for s in SPLITS:
        print(f"  {s:5s}: {c[s]['clips']:5d} clips  {c[s]['windows']:6d} windows  {c[s]['minutes']:7.2f} min  "
              f"{len(meta['short_clips']['per_split'][s])} short")
    print(f"  short clips (< {meta['window']} frames, no window, kept in frames): {meta['short_clips']['count']}")
    print(f"  scale to cm: {meta['scale_to_cm']}; skipped files: {len(meta['skipped'])}")
    if meta["eval_only"]:
        print(f"  evaluation only (no training split): seeds generation, feeds reconstruction; stats from {meta['stats_from']}")
    print(f"  round-trip error max {meta['checks']['roundtrip_error_cm_max']:.2e} cm; "
          f"bone-length CV max {meta['checks']['bone_length_cv_max']:.2e}; {meta['timing_s']['total']:.1f} s")
    return 0


def add_inspect_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="a folder written by graphmoglow prepare")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def inspect_command(args: argparse.Namespace) -> int:
    info = inspect(args.dir)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{args.dir}: skeleton {info['skeleton']}, {info['fps']:g} fps, window {info['window']}, overlap {info['overlap']}")
    names = ("sideways", "forward", "rotational")
    for s, e in info["splits"].items():
        line = f"  {s:5s}: {e['clips']:5d} clips  {e['windows']:6d} windows  {e['minutes']:7.2f} min  {e['short_clips']} short"
        print(line)
        if "control_min" in e:
            print("         control ranges: " + ", ".join(
                f"{n} [{lo:.3g}, {hi:.3g}]" for n, lo, hi in zip(names, e["control_min"], e["control_max"])))
    print("  bone lengths (from to_world positions): mean cm, CV pooled over clips, max CV within a clip")
    for b in info["bones"]:
        print(f"    {b['bone']:24s} {b['mean_cm']:8.3f}  {b['cv_pooled']:.2e}  {b['cv_within_clip_max']:.2e}")
    sc = info["short_clips"]
    if sc:
        print(f"  short clips: {sc.get('count', 0)} ({sc.get('policy', '')})")
    for k, v in info["checks"].items():
        print(f"  {k}: {v:.3e}")
    return 0
