"""Autoregressive generation under a control path (paper Sec. III-C), and sequence files.

`generate` is the Python entry point: it takes a trained flow (graphmoglow.models, see
docs/CONTRACTS.md), seed histories of H real frames, per-frame controls for the frames to
generate and an optional missing-marker mask on the seeds, and runs `model.sample_step`
one frame at a time with *all* samples of all seeds in one batch, the recurrent state
carried explicitly.  `graphmoglow generate` (``generate_command``) picks the seeds from a
prepared split (or a file), builds the controls (`graphmoglow.controls`) and the mask
(`graphmoglow.masks`) and writes a sequence file.

Sequence files (`save_sequence` / `load_sequence`, the contract in docs/CONTRACTS.md) are
what generate and reconstruct write and evaluate, render and export read.

Missing markers (paper protocol): hidden seed markers are zeroed before the model sees
them and passed as ``history_mask`` (True = observed); the model replaces them according
to its ``mask_fill`` setting (see `graphmoglow.models`) before they condition anything.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import save_npz
from .errors import GraphMoGlowError, InputFileError
from .features import integrate_root, n_joints_of
from .skeleton import PRESETS, Skeleton


# --- sequence files ----------------------------------------------------------------------


@dataclass
class SequenceData:
    """The contents of a sequence file (generate / reconstruct output).

    Arguments:
        clips: (N, T, D) float32 features, cm, prepared layout (NaN where missing).
        mask: (N, T, M) bool, True where a marker was hidden / missing.
        generated: (N, T) bool, frames produced by the model.
        seed_index: (N,) int64, which seed (or input sequence) each row comes from.
        origin: (N, 3) float64 root (x, z, theta) at frame 0.
        ground_truth: (N, T, D) float32 or None.
        header: the JSON header as a dict ({} for plain MoGlow npz files).
        path: the file it came from.
    """

    clips: np.ndarray
    mask: np.ndarray
    generated: np.ndarray
    seed_index: np.ndarray
    origin: np.ndarray
    ground_truth: np.ndarray | None
    header: dict
    path: str = ""

    def skeleton(self, fallback: str | None = None) -> Skeleton:
        """The header's skeleton, else preset `fallback`, else the 21-joint Edinburgh layout."""
        if "skeleton" in self.header:
            return Skeleton.from_dict(self.header["skeleton"])
        name = fallback or "edinburgh21"
        if name not in PRESETS:
            raise GraphMoGlowError(f"unknown skeleton {name!r}; presets: {', '.join(PRESETS)}")
        skel = PRESETS[name]
        if skel.n_joints != self.clips.shape[-1] // 3 - 1:
            raise InputFileError(self.path, f"{self.clips.shape[-1]} channels do not fit skeleton {name}")
        return skel

    @property
    def fps(self) -> float:
        return float(self.header.get("fps", 20.0))


def save_sequence(
    path: str | Path,
    clips: np.ndarray,
    mask: np.ndarray,
    generated: np.ndarray,
    seed_index: np.ndarray,
    header: dict,
    origin: np.ndarray | None = None,
    ground_truth: np.ndarray | None = None,
) -> None:
    """Write a sequence file atomically (an existing file survives a failure)."""
    n, t, d = clips.shape
    m = n_joints_of(d)
    if mask.shape != (n, t, m) or generated.shape != (n, t) or seed_index.shape != (n,):
        raise ValueError(f"sequence arrays disagree: clips {clips.shape}, mask {mask.shape}, generated {generated.shape}")
    arrays: dict[str, Any] = {
        "clips": clips.astype(np.float32, copy=False),
        "mask": mask.astype(bool, copy=False),
        "generated": generated.astype(bool, copy=False),
        "seed_index": seed_index.astype(np.int64, copy=False),
        "origin": (np.zeros((n, 3)) if origin is None else origin).astype(np.float64, copy=False),
        "header": np.array(json.dumps(header)),
    }
    if ground_truth is not None:
        arrays["ground_truth"] = ground_truth.astype(np.float32, copy=False)
    save_npz(path, **arrays)


def _prepared_header(path: Path) -> dict:
    """Skeleton and fps of a prepared split (``DIR/test.npz`` beside ``DIR/meta.json``), so
    that header-less prepared files render and export with their own joint names."""
    meta_path = path.parent / "meta.json"
    if not meta_path.exists():
        return {}
    try:
        meta = json.loads(meta_path.read_text())
        return {"skeleton": meta["skeleton"], "fps": float(meta["fps"]), "source": str(meta_path)}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        return {}  # not a prepared folder's meta: behave as for any plain npz


def load_sequence(path: str | Path) -> SequenceData:
    """Read a sequence file, or any npz with a (N, T, 3M+3) ``clips`` array (MoGlow's files,
    prepared splits): missing fields get neutral defaults (mask from NaNs, nothing generated)."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        if not path.exists():
            raise
        raise InputFileError(path, f"not a readable npz file ({e})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise InputFileError(path, "not an npz archive (a single .npy array?); expected an npz with 'clips'")
    with z:
        if "clips" not in z:
            raise InputFileError(path, f"no 'clips' array (found: {', '.join(z.files)})")
        clips = np.asarray(z["clips"], dtype=np.float32)
        if clips.ndim == 2:
            clips = clips[None]
        if clips.ndim != 3:
            raise InputFileError(path, f"'clips' has shape {clips.shape}; expected (N, T, 3M+3)")
        try:
            m = n_joints_of(clips.shape[-1])
        except ValueError as e:
            raise InputFileError(path, str(e)) from None
        n, t, _ = clips.shape
        pose = clips[..., : 3 * m].reshape(n, t, m, 3)
        mask = np.asarray(z["mask"], dtype=bool) if "mask" in z else np.isnan(pose).any(-1)
        generated = np.asarray(z["generated"], dtype=bool) if "generated" in z else np.zeros((n, t), bool)
        seed_index = np.asarray(z["seed_index"], dtype=np.int64) if "seed_index" in z else np.arange(n)
        origin = np.asarray(z["origin"], dtype=np.float64) if "origin" in z else np.zeros((n, 3))
        gt = np.asarray(z["ground_truth"], dtype=np.float32) if "ground_truth" in z else None
        header: dict = {}
        if "header" in z:
            try:
                header = json.loads(str(z["header"]))
            except json.JSONDecodeError as e:
                raise InputFileError(path, f"header is not JSON ({e})") from None
    if not header:
        header = _prepared_header(path)
    if mask.shape != (n, t, m) or generated.shape != (n, t) or origin.shape != (n, 3):
        raise InputFileError(path, f"mask/generated/origin shapes {mask.shape}/{generated.shape}/{origin.shape} do not match clips {clips.shape}")
    if gt is not None and gt.shape != clips.shape:
        raise InputFileError(path, f"ground_truth {gt.shape} does not match clips {clips.shape}")
    return SequenceData(clips, mask, generated, seed_index, origin, gt, header, str(path))


# --- generation --------------------------------------------------------------------------


def generate(
    model: Any,
    seeds: np.ndarray,
    controls: np.ndarray,
    frames: int,
    samples: int = 1,
    temperature: float = 1.0,
    mask: np.ndarray | None = None,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Continue each seed history for `frames` frames, `samples` times, in one batch.

    Arguments:
        model: a MotionFlow (``history``, ``initial_state``, ``sample_step``).
        seeds: (S, H, D) real frames in cm (pose + control), H = ``model.history``.
        controls: (S, frames, 3) controls of the frames to generate (cm/frame, rad/frame).
        frames: number of frames to generate.
        samples: samples per seed; row ``i * samples + k`` is sample k of seed i.
        temperature: standard deviation of the latent Gaussian (1 = the model's density).
        mask: (S, H, M) or (S * samples, H, M) bool, True = marker hidden from the model.
        seed: seeds the latent draws; the same seed gives the same output.

    Returns:
        ``clips`` (S * samples, H + frames, D) float32 with the true seed values in the first
        H frames, ``mask`` (S * samples, H + frames, M) bool (hidden seed markers),
        ``generated`` (S * samples, H + frames) bool, ``seed_index`` (S * samples,) int64.
    """
    import torch

    seeds = np.asarray(seeds, dtype=np.float32)
    s, h, d = seeds.shape
    m = n_joints_of(d)
    if h != model.history:
        raise GraphMoGlowError(f"seeds have {h} frames; the model needs its history of {model.history}")
    controls = np.asarray(controls, dtype=np.float32)
    if controls.shape != (s, frames, 3):
        raise GraphMoGlowError(f"controls have shape {controls.shape}; expected {(s, frames, 3)}")
    b = s * samples
    rep = np.repeat(np.arange(s), samples)
    full_mask = np.zeros((b, h + frames, m), dtype=bool)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        mask = mask[rep] if mask.shape[0] == s and samples > 1 else mask
        if mask.shape != (b, h, m):
            raise GraphMoGlowError(f"mask has shape {mask.shape}; expected {(b, h, m)} or {(s, h, m)}")
        full_mask[:, :h] = mask

    buf = np.zeros((b, h + frames, d), dtype=np.float32)
    buf[:, :h] = seeds[rep]
    buf[:, h:, 3 * m :] = controls[rep]
    # Hidden seed markers are zeroed so that nothing of them can reach the model even if a
    # model ignored the mask; the model then fills them as its mask_fill says.
    pose = buf[:, :h, : 3 * m].reshape(b, h, m, 3)
    pose[full_mask[:, :h]] = 0.0
    any_mask = bool(full_mask.any())

    gen = torch.Generator().manual_seed(int(seed))
    x = torch.from_numpy(buf)
    observed = torch.from_numpy(~full_mask)
    model.eval()
    with torch.inference_mode():
        state = model.initial_state(b)
        for t in range(h, h + frames):
            # Draw z ourselves (seeded generator, scaled by the temperature) so that the
            # output depends only on `seed`, not on the global torch RNG.
            z = torch.randn(b, 3 * m, generator=gen) * temperature
            hm = observed[:, t - h : t] if any_mask and t - h < h else None
            new_pose, state = model.sample_step(x[:, t - h : t], x[:, t, 3 * m :], state, 1.0, hm, z)
            x[:, t, : 3 * m] = new_pose
    out = x.numpy().copy()
    out[:, :h] = seeds[rep]  # the true seed values, hidden markers included (see `mask`)
    generated = np.zeros((b, h + frames), dtype=bool)
    generated[:, h:] = True
    return {"clips": out, "mask": full_mask, "generated": generated, "seed_index": rep.astype(np.int64)}


# --- seeds from data -----------------------------------------------------------------------


@dataclass
class SeedSet:
    """Seed windows cut from a split's full clips.

    Arguments:
        windows: (S, L, D) float32 frames from the window's start (L = H, or H + frames
            when the data's control and ground truth are used).
        origin: (S, 3) world root (x, z, theta) at each window's first frame.
        clip: (S,) int64 index of the clip each window comes from; start: (S,) first frame.
        names: clip name per window.
        report: counts of what was used, skipped and reused (goes into the header).
    """

    windows: np.ndarray
    origin: np.ndarray
    clip: np.ndarray
    start: np.ndarray
    names: list[str]
    report: dict


def cut_seeds(
    clips: list[np.ndarray],
    length: int,
    n_seeds: int | None,
    origins: np.ndarray | None = None,
    names: list[str] | None = None,
    source: str = "",
    stride: int | None = None,
) -> SeedSet:
    """Windows of `length` frames starting every `stride` frames (default `length`: no
    overlap): the first window of every long-enough clip, then every clip's second window,
    and so on, until `n_seeds` (all windows if None).

    Clips shorter than `length` are skipped (counted in the report).  If more seeds are
    asked for than there are windows, windows are reused in the same order (their samples
    still differ: every row draws its own latents); the report says how many.
    """
    order: list[tuple[int, int]] = []
    stride = length if stride is None else int(stride)
    per_clip = [(len(c) - length) // stride + 1 if len(c) >= length else 0 for c in clips]
    for k in range(max(per_clip, default=0)):
        order.extend((i, k * stride) for i, n in enumerate(per_clip) if n > k)
    skipped = sum(1 for n in per_clip if n == 0)
    if not order:
        longest = max((len(c) for c in clips), default=0)
        raise GraphMoGlowError(
            f"{source}: no clip has the {length} frames needed (longest has {longest}); "
            "ask for fewer --frames or use a synthetic --control"
        )
    want = len(order) if n_seeds is None else int(n_seeds)
    reused = max(0, want - len(order))
    picked = [order[i % len(order)] for i in range(want)]
    windows = np.stack([clips[i][s : s + length] for i, s in picked]).astype(np.float32)
    origin = np.zeros((want, 3))
    for row, (i, s) in enumerate(picked):
        o = np.zeros(3) if origins is None else np.asarray(origins[i], dtype=np.float64)
        if s:
            pos, theta = integrate_root(clips[i][: s + 1, -3:].astype(np.float64), o)
            origin[row] = [pos[s, 0], pos[s, 1], theta[s]]
        else:
            origin[row] = o
    report = {
        "clips": len(clips),
        "clips_too_short": skipped,
        "windows_available": len(order),
        "seeds": want,
        "seeds_reused": reused,
        "window_frames": length,
    }
    return SeedSet(
        windows,
        origin,
        np.array([i for i, _ in picked], dtype=np.int64),
        np.array([s for _, s in picked], dtype=np.int64),
        [(names[i] if names is not None else str(i)) for i, _ in picked],
        report,
    )


# --- command line ----------------------------------------------------------------------------


def add_generate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="trained model (graphmoglow train)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="prepared data folder whose split provides the seeds")
    src.add_argument("--seed-file", help="npz with 'clips' (N, >= H, D): seeds = its first H frames")
    p.add_argument("--split", default="test", help="split of --data to seed from (default test)")
    p.add_argument("--frames", type=int, default=100, help="frames to generate after the seed (default 100)")
    p.add_argument("--seeds", type=int, default=None,
                   help="number of seed windows (default: every non-overlapping window of every "
                        "long-enough clip; windows are reused if more are asked for)")
    p.add_argument("--samples", type=int, default=1, help="samples per seed (default 1)")
    p.add_argument("--temperature", type=float, default=1.0, help="latent standard deviation (default 1)")
    p.add_argument("--control", default="data",
                   help="data | straight[:SPEED] | circle[:RADIUS[:SPEED]] | sine[:AMP[:PERIOD[:SPEED]]] | "
                        "FILE.csv (SPEED cm/s, RADIUS/AMP cm, PERIOD s; CSV rows: sideways, forward cm/frame, "
                        "rotational rad/frame).  'data' uses the seed clip's own controls; clips shorter "
                        "than history + frames are skipped (counted in the header)")
    p.add_argument("--mask", default="none",
                   help="markers hidden in the seed history: none | right_arm | left_leg | "
                        "right_arm+left_leg | randomK (random4) | JOINT,JOINT,...  Hidden markers are zeroed "
                        "and passed as history_mask; the model then replaces them as its mask_fill config "
                        "says before they condition anything: 'zero' (default) = 0 cm in the root frame of "
                        "their frame (the paper's protocol: the markers simply read as absent, at the root), "
                        "'mean' = the training mean (0 after the model's standardisation).  The output "
                        "header records which")
    p.add_argument("--gaps", default=None,
                   help="frames of the seed the mask applies to: START:END[,...] or random:RATE:MEANLEN "
                        "(default: all seed frames)")
    p.add_argument("--seed", type=int, default=0, help="random seed (latents, random masks); same seed, same output")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--out", required=True, help="output sequence file (.npz)")


def _mask_fill_of(model: Any) -> str:
    cfg = getattr(model, "config", None)
    return str(getattr(cfg, "mask_fill", "unknown"))


def generate_command(args: argparse.Namespace) -> int:
    import torch

    from . import masks as masks_mod
    from .controls import make_control
    from .checkpoint import load_checkpoint

    if args.frames < 1 or args.samples < 1:
        raise GraphMoGlowError("--frames and --samples must be >= 1")
    if args.seeds is not None and args.seeds < 1:
        raise GraphMoGlowError("--seeds must be >= 1")
    model, info = load_checkpoint(args.checkpoint, map_location=args.device)
    model = model.to(args.device)
    skeleton = Skeleton.from_dict(info["skeleton"])
    meta = info.get("data") or {}
    fps = float(meta.get("fps", 20.0))
    h = int(model.history)
    setting = masks_mod.parse_mask(args.mask, skeleton, args.gaps)  # fail fast on a bad option
    use_data_control = args.control == "data"
    length = h + args.frames if use_data_control else h

    origins = names = None
    if args.data:
        from .data import load_prepared

        prepared = load_prepared(args.data)
        clips = prepared.clips(args.split)
        origins = prepared.clip_origins(args.split)
        names = list(prepared.clip_names(args.split))
        fps = float(prepared.fps)
        source = f"{args.data} ({args.split})"
        if prepared.skeleton.n_joints != skeleton.n_joints:
            raise GraphMoGlowError(f"{args.data}: skeleton {prepared.skeleton.name} does not match the checkpoint's {skeleton.name}")
    else:
        seq = load_sequence(args.seed_file)
        if np.isnan(seq.clips).any():
            raise InputFileError(args.seed_file, "seed frames contain NaN; use graphmoglow reconstruct for missing markers")
        clips = list(seq.clips)
        origins = seq.origin
        source = args.seed_file
    if clips and clips[0].shape[-1] != 3 * skeleton.n_joints + 3:
        raise GraphMoGlowError(f"{source}: {clips[0].shape[-1]} channels, the checkpoint expects {3 * skeleton.n_joints + 3}")
    # Synthetic controls need only the H seed frames, but seeds stay as far apart as with
    # data control so that both settings draw from the same places.
    seeds = cut_seeds(clips, length, args.seeds, origins, names, source, stride=h + args.frames)
    s = len(seeds.windows)
    if use_data_control:
        control = seeds.windows[:, h:, -3:]
        ground_truth = np.repeat(seeds.windows, args.samples, axis=0)
    else:
        control = np.broadcast_to(make_control(args.control, args.frames, fps), (s, args.frames, 3))
        ground_truth = None

    b = s * args.samples
    mask = setting.build(b, h, skeleton.n_joints, seed=args.seed, default_span=(0, h))

    t0 = time.perf_counter()
    out = generate(model, seeds.windows[:, :h], control, args.frames, args.samples, args.temperature, mask, args.seed)
    seconds = time.perf_counter() - t0
    if not np.isfinite(out["clips"]).all():
        bad = int((~np.isfinite(out["clips"])).any(axis=(1, 2)).sum())
        print(f"warning: {bad} of {b} sequences contain non-finite values")
    header = {
        "command": "generate",
        "checkpoint": str(Path(args.checkpoint).resolve()),
        "model": getattr(getattr(model, "config", None), "model", None),
        "mask_fill": _mask_fill_of(model),
        "settings": {k: v for k, v in vars(args).items() if k not in ("func",)},
        "seed": args.seed,
        "skeleton": skeleton.to_dict(),
        "fps": fps,
        "history": h,
        "source": source,
        "seeds": seeds.report,
        "seed_clips": seeds.names,
        "seed_starts": seeds.start.tolist(),
        "seconds": round(seconds, 3),
        "torch": torch.__version__,
    }
    rep = np.repeat(np.arange(s), args.samples)
    # seed_index names the distinct seed *window*: rows that reuse a window (more seeds asked
    # for than the data has) share it, so diversity is measured over every sample of a history.
    _, window_of_seed = np.unique(np.stack([seeds.clip, seeds.start], axis=1), axis=0, return_inverse=True)
    seed_index = window_of_seed.reshape(-1)[rep].astype(np.int64)
    save_sequence(args.out, out["clips"], out["mask"], out["generated"], seed_index, header,
                  origin=seeds.origin[rep], ground_truth=ground_truth)
    r = seeds.report
    print(
        f"generated {b} sequences x {args.frames} frames ({s} seeds x {args.samples} samples) in {seconds:.2f} s "
        f"({1000 * seconds / args.frames:.1f} ms/frame); clips too short: {r['clips_too_short']} of {r['clips']}, "
        f"seed windows reused: {r['seeds_reused']}; mask {args.mask}: {int(out['mask'].sum())} hidden markers -> {args.out}"
    )
    return 0
