"""The source files of ``graphmoglow prepare``, read into clips of features.

Where it sits: the first half of `graphmoglow.prepare`'s pipeline, on top of the readers
(`graphmoglow.io.bvh`, `graphmoglow.io.npz`) and `features`: `find_sources` expands the
command's files and folders, `read_clips` turns one file into `Clip` values (pick the
skeleton preset's joints, resample, FK, scale to cm, `features.from_world`, with the checks
of a damaged file), `read_all` reads every file through a small process pool (skipping bad
files with ``--skip-bad``) and `common_skeleton` is the one skeleton they must share.
`prepare` then splits, indexes and writes them.
"""

from __future__ import annotations

import multiprocessing
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from . import features as F
from . import skeleton as S
from .errors import GraphMoGlowError, InputFileError

if TYPE_CHECKING:
    from .prepare import PrepareConfig

MAX_WORLD_CM = 1e7  # 100 km: a joint farther from the origin than this is a damaged file


@dataclass
class Clip:
    """One clip's features and provenance (what a reader worker returns)."""

    name: str
    path: str
    skeleton: S.Skeleton
    features: np.ndarray  # (T, D) float32
    origin: np.ndarray  # (3,) float64
    scale: float = 1.0
    roundtrip_cm: float = 0.0  # max joint error of to_world(float32 features) vs FK positions
    bone_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bone_std: np.ndarray = field(default_factory=lambda: np.zeros(0))


def find_sources(sources: Sequence[str]) -> list[Path]:
    """Expand files and folders into a sorted list of *.bvh / *.npz files."""
    out: list[Path] = []
    for s in sources:
        p = Path(s)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.suffix.lower() in (".bvh", ".npz") and q.is_file())
            if not found:
                raise GraphMoGlowError(f"{p}: no .bvh or .npz files in this folder")
            out.extend(found)
        elif p.is_file():
            if p.suffix.lower() not in (".bvh", ".npz"):
                raise InputFileError(p, "unsupported file type (expected .bvh or .npz)")
            out.append(p)
        else:
            raise GraphMoGlowError(f"{p}: no such file or folder")
    seen: set[Path] = set()
    return [p for p in out if not (p.resolve() in seen or seen.add(p.resolve()))]


def _bone_stats(world: np.ndarray, skel: S.Skeleton) -> tuple[np.ndarray, np.ndarray]:
    bones = skel.bones
    lengths = np.linalg.norm(world[:, [c for _, c in bones]] - world[:, [p for p, _ in bones]], axis=-1)
    return lengths.mean(0), lengths.std(0)


def _finish(name: str, path: str, skel: S.Skeleton, world: np.ndarray, cfg: PrepareConfig, scale: float) -> Clip:
    if len(world) < 2:
        raise InputFileError(path, f"only {len(world)} frame at {cfg.fps:g} fps; at least 2 are needed")
    _check_world(path, world)
    with np.errstate(all="ignore"):  # a degenerate pose gives NaN features, refused just below
        feats, origin = F.from_world(world, skel, cfg.fps, cfg.facing_sigma_s)
    if not (np.isfinite(feats).all() and np.isfinite(origin).all()):
        raise InputFileError(path, "the features are not finite (degenerate poses: hips and shoulders give no facing?)")
    feats32 = feats.astype(np.float32)
    back = F.to_world(feats32, origin)
    err = float(np.linalg.norm(back - world[:-1], axis=-1).max())
    bm, bs = _bone_stats(world, skel)
    return Clip(name, path, skel, feats32, origin, scale, err, bm, bs)


def _check_world(path: str, world: np.ndarray) -> None:
    """World joint positions (cm) must be finite and within `MAX_WORLD_CM` of the origin."""
    if not np.isfinite(world).all():
        raise InputFileError(path, "joint positions are not finite (huge offsets or positions in the file?)")
    far = float(np.abs(world).max()) if world.size else 0.0
    if far > MAX_WORLD_CM:
        raise InputFileError(path, f"a joint is {far:.3g} cm from the origin: not motion capture (limit {MAX_WORLD_CM:g} cm)")


def read_clips(path: Path, cfg: PrepareConfig) -> list[Clip]:
    """The clips of one source file (one for BVH, one per row for npz)."""
    from .io.bvh import guess_scale_to_cm, read_bvh
    from .io.npz import read_moglow_npz

    spath = str(path)
    if path.suffix.lower() == ".bvh":
        motion = read_bvh(path)
        try:
            skel = S.resolve(cfg.skeleton, motion.names)
        except GraphMoGlowError as e:
            raise InputFileError(spath, str(e)) from None
        with np.errstate(all="ignore"):  # huge angles / offsets: checked as positions below
            every = motion.world_positions(fps=cfg.fps)
            # a source name is a joint, or a point between two (`skeleton.source_parts`)
            world = np.stack([sum(w * every[:, motion.names.index(p)] for p, w in S.source_parts(n))
                              for n in (skel.source_names or skel.names)], axis=1)
        _check_world(spath, world)
        if cfg.scale == "auto":
            # Thigh + shin from the skeleton (heel -> knee -> hip), not from fixed indices.
            knee = skel.parents[skel.heels[0]]
            hip = skel.parents[knee]
            leg = float(np.linalg.norm(world[0, hip] - world[0, knee]) + np.linalg.norm(world[0, knee] - world[0, skel.heels[0]]))
            scale = guess_scale_to_cm(leg)
        else:
            scale = float(cfg.scale)
        return [_finish(path.stem, spath, skel, world * scale, cfg, scale)]

    skel = S.get("edinburgh21" if cfg.skeleton == "auto" else cfg.skeleton)
    clips = read_moglow_npz(path, skel.n_joints)
    ratio = cfg.input_fps / cfg.fps
    step = int(round(ratio))
    if abs(ratio - step) > 1e-6 or step < 1:
        raise InputFileError(
            spath, f"npz input at {cfg.input_fps:g} fps cannot be brought to {cfg.fps:g} fps "
            "without joint rotations (only whole-number downsampling of positions keeps bones exact)"
        )
    out = []
    for i, clip in enumerate(clips):
        name = f"{path.stem}_{i:05d}"
        if step == 1:
            # Already features at the target rate: keep the field's own values untouched.
            world = F.to_world(clip)
            bm, bs = _bone_stats(world, skel)
            out.append(Clip(name, spath, skel, clip.astype(np.float32), np.zeros(3), 1.0, 0.0, bm, bs))
        else:
            out.append(_finish(name, spath, skel, F.to_world(clip)[::step], cfg, 1.0))
    return out


def _worker(args: tuple[str, PrepareConfig]) -> tuple[str, list[Clip] | None, str | None]:
    # Errors travel back as text: InputFileError's constructor does not survive pickling.
    path, cfg = args
    try:
        return path, read_clips(Path(path), cfg), None
    except GraphMoGlowError as e:
        return path, None, str(e)


def read_all(files: list[Path], cfg: PrepareConfig) -> tuple[list[Clip], list[str]]:
    jobs = [(str(f), cfg) for f in files]
    results: list[Clip] = []
    skipped: list[str] = []
    if cfg.workers > 1 and len(files) > 4:
        methods = multiprocessing.get_all_start_methods()
        ctx = multiprocessing.get_context("fork" if "fork" in methods else None)
        with ctx.Pool(min(cfg.workers, len(files))) as pool:
            it = pool.imap(_worker, jobs, chunksize=8)
            for path, clips, err in it:
                if not _keep(path, clips, err, cfg, results, skipped):
                    pool.terminate()
                    raise GraphMoGlowError(err)
    else:
        for job in jobs:
            path, clips, err = _worker(job)
            if not _keep(path, clips, err, cfg, results, skipped):
                raise GraphMoGlowError(err)
    return results, skipped


def _keep(path: str, clips: list[Clip] | None, err: str | None, cfg: PrepareConfig, results: list[Clip], skipped: list[str]) -> bool:
    if err is None:
        results.extend(clips or [])
        return True
    if not cfg.skip_bad:
        return False
    print(f"graphmoglow prepare: warning: skipping {err}", file=sys.stderr)
    skipped.append(err)
    return True


def common_skeleton(clips: list[Clip]) -> S.Skeleton:
    kinds = sorted({c.skeleton.name for c in clips})
    if len(kinds) > 1:
        examples = {k: next(c.path for c in clips if c.skeleton.name == k) for k in kinds}
        raise GraphMoGlowError(
            "sources use different skeletons: " + "; ".join(f"{k} (e.g. {p})" for k, p in examples.items())
            + "; prepare them separately or pass --skeleton"
        )
    namings = {c.skeleton.source_names for c in clips}
    # One naming for all files: keep it (export can then write the source names); several
    # namings of the same preset (cgspeed and ASF CMU files): keep the preset's own names.
    return clips[0].skeleton if len(namings) == 1 else S.get(kinds[0])
