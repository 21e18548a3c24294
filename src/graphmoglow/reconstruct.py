"""Missing-marker reconstruction by forward and time-reversed generation (paper Sec. III-C).

Where it sits: uses a trained flow (graphmoglow.models API, docs/CONTRACTS.md), the masks of
`graphmoglow.masks` and the sequence files of `graphmoglow.sampling`; evaluated by
`graphmoglow.evaluate` (hidden-marker error, bone lengths, footsteps).

Two procedures (``--procedure``):

* ``paper`` -- the paper's: the model sees the masked first H frames (the past), *generates*
  every later frame from them under the input's controls, then the generated sequence and
  its controls are reversed in time (`features.reverse`, with the one-frame control shift)
  and the model, conditioned on the reversed generated frames, generates the frames of the
  past; their values fill the holes of the first H frames.  Holes after frame H are filled
  from the forward generation.
* ``fill`` (default; a generalisation for holes anywhere in a take) -- a forward pass runs
  through the *observed* sequence: every frame t >= H is conditioned on the H frames before it
  (observed values, plus values already filled, all marked observed; hidden ones masked as
  the model's ``mask_fill`` says) and, where frame t has missing markers, a pose is sampled and
  only its missing markers are kept.  The recurrent state is then advanced with the merged
  frame (``log_prob_step``), so later frames are conditioned on what is really there.  A
  reverse pass does the same on the reversed sequence and fills what is left: the holes in the
  first H frames, which nothing precedes.

Improvement over one sample (``--samples N --combine best|mean``): N candidate poses per
frame; ``best`` keeps the candidate whose *observed* markers of the same frame agree best
with the observation (squared cm), ``mean`` averages the candidates' missing markers.

Guarantees: observed values and the controls come back bit-identical (the output is a copy of
the input with only the missing entries replaced) and the output has the input's shape.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from .errors import GraphMoGlowError, InputFileError
from .features import n_joints_of, reverse
from .skeleton import Skeleton

PROCEDURES = ("fill", "paper")
COMBINE = ("best", "mean")


def _poses(a: np.ndarray) -> np.ndarray:
    """A writable (..., T, M, 3) *view* of the pose channels of features a (..., T, 3M+3)."""
    m = n_joints_of(a.shape[-1])
    v = a[..., : 3 * m].reshape(*a.shape[:-1], m, 3)
    assert np.shares_memory(v, a), "pose view must not be a copy"
    return v


def _repeat_state(state: Any, n: int) -> Any:
    """Repeat every (layers, B, hidden) tensor of a state pytree n times along the batch."""
    if isinstance(state, (tuple, list)):
        return type(state)(_repeat_state(s, n) for s in state)
    return state.repeat(1, n, 1) if state.dim() == 3 else state.repeat(n, *([1] * (state.dim() - 1)))


def _pick_state(state: Any, idx: Any) -> Any:
    """Rows `idx` (B,) of a state repeated candidate-major (row k * B + b)."""
    if isinstance(state, (tuple, list)):
        return type(state)(_pick_state(s, idx) for s in state)
    return state[:, idx] if state.dim() == 3 else state[idx]


def _pass(
    model: Any,
    work: np.ndarray,
    known: np.ndarray,
    generate_all: bool,
    samples: int,
    combine: str,
    gen: Any,
) -> None:
    """One pass in time order over frames H..T-1 of work (B, T, D), in place.

    `known` (B, T, M) marks markers observed or already filled (updated in place).
    With `generate_all`, every frame t >= H is replaced by a generated pose (the paper's
    forward pass); otherwise only unknown markers are filled and known ones condition.
    """
    import torch

    b, t_len, d = work.shape
    m = n_joints_of(d)
    h = model.history
    x = torch.from_numpy(work)
    kn = torch.from_numpy(known)
    state = model.initial_state(b)
    for t in range(h, t_len):
        hist = x[:, t - h : t]
        ctrl = x[:, t, 3 * m :]
        hmask = kn[:, t - h : t]
        hmask_arg = None if bool(hmask.all()) else hmask
        missing = ~kn[:, t]
        if generate_all:
            z = torch.randn(b, 3 * m, generator=gen)
            pose, state = model.sample_step(hist, ctrl, state, 1.0, hmask_arg, z)
            x[:, t, : 3 * m] = pose
            kn[:, t] = True
            continue
        if bool(missing.any()):
            n = samples
            z = torch.randn(n * b, 3 * m, generator=gen)
            cand, _ = model.sample_step(
                hist.repeat(n, 1, 1), ctrl.repeat(n, 1), _repeat_state(state, n), 1.0,
                None if hmask_arg is None else hmask_arg.repeat(n, 1, 1), z,
            )
            cand = cand.reshape(n, b, m, 3)
            obs = x[:, t, : 3 * m].reshape(b, m, 3)
            if n == 1:
                chosen = cand[0]
            elif combine == "mean":
                chosen = cand.mean(dim=0)
            else:
                # agreement with the observed markers of this very frame
                err = ((cand - obs[None]) ** 2).sum(-1)  # (n, b, m)
                err = (err * kn[:, t][None].to(err.dtype)).sum(-1)  # (n, b)
                best = err.argmin(dim=0)
                chosen = cand[best, torch.arange(b)]
            merged = torch.where(missing[..., None], chosen, obs)
            x[:, t, : 3 * m] = merged.reshape(b, 3 * m)
            kn[:, t] = True
        # Advance the recurrent state with the frame as it now stands (observed + filled).
        _, state = model.log_prob_step(hist, ctrl, x[:, t, : 3 * m], state, hmask_arg)


def _check_filled(known: np.ndarray, t_len: int, h: int) -> None:
    if not known.all():
        raise GraphMoGlowError(
            f"sequences of {t_len} frames are too short to fill holes in their first {h} frames "
            f"(the reverse pass needs at least {2 * h} frames)"
        )


def reconstruct(
    model: Any,
    clips: np.ndarray,
    mask: np.ndarray,
    procedure: str = "fill",
    samples: int = 1,
    combine: str = "best",
    seed: int = 0,
) -> np.ndarray:
    """Fill the masked markers of clips (N, T, D) cm; mask (N, T, M) True = missing.

    Returns a copy of `clips` in which only the masked pose entries are replaced (observed
    values and controls are bit-identical; NaN inputs at masked entries are fine).
    """
    import torch

    if procedure not in PROCEDURES:
        raise GraphMoGlowError(f"unknown procedure {procedure!r}; choose {', '.join(PROCEDURES)}")
    if combine not in COMBINE:
        raise GraphMoGlowError(f"unknown combine {combine!r}; choose {', '.join(COMBINE)}")
    if samples < 1:
        raise GraphMoGlowError("--samples must be >= 1")
    clips = np.asarray(clips, dtype=np.float32)
    mask = np.asarray(mask, dtype=bool)
    n, t_len, d = clips.shape
    m = n_joints_of(d)
    h = model.history
    if mask.shape != (n, t_len, m):
        raise GraphMoGlowError(f"mask has shape {mask.shape}; expected {(n, t_len, m)}")
    if t_len <= h:
        raise GraphMoGlowError(f"sequences have {t_len} frames; reconstruction needs more than the history of {h}")
    unmasked_nan = np.isnan(clips[..., : 3 * m].reshape(n, t_len, m, 3)).any(-1) & ~mask
    if unmasked_nan.any() or np.isnan(clips[..., 3 * m :]).any():
        raise GraphMoGlowError("NaN values outside the mask (or in the controls); mark them missing")

    work = clips.copy()
    pose = _poses(work)
    pose[mask] = 0.0  # what the model is shown (and what mask_fill replaces)
    known = ~mask
    gen = torch.Generator().manual_seed(int(seed))
    model.eval()
    with torch.inference_mode():
        if procedure == "paper":
            fwd, fwd_known = work.copy(), known.copy()
            fwd_known[:, h:] = True
            _pass(model, fwd, fwd_known, True, 1, combine, gen)
            # The generated future replaces the input after H, only as conditioning.
            late = mask.copy()
            late[:, :h] = False
            pose[late] = _poses(fwd)[late]
            rev = reverse(fwd)
            rev_known = np.ones_like(known)
            rev_known[:, t_len - h :] = known[:, :h][:, ::-1]
            _pass(model, rev, rev_known, False, samples, combine, gen)
            _check_filled(rev_known, t_len, h)
            early = mask.copy()
            early[:, h:] = False
            pose[early] = _poses(rev)[:, ::-1][early]
        else:
            _pass(model, work, known, False, samples, combine, gen)
            if not known.all():
                rev = reverse(work)
                rev_known = known[:, ::-1].copy()
                _pass(model, rev, rev_known, False, samples, combine, gen)
                _check_filled(rev_known, t_len, h)
                still = ~known
                pose[still] = _poses(rev)[:, ::-1][still]
    out = clips.copy()
    _poses(out)[mask] = pose[mask]
    return out


# --- inputs --------------------------------------------------------------------------------


def read_input(path: str | Path, skeleton: Skeleton, fps: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """clips (N, T, D), origin (N, 3) and the input's header from a .npz or .bvh file."""
    from .sampling import load_sequence

    path = Path(path)
    if path.suffix.lower() == ".bvh":
        # The same reader, joint selection, unit detection and features as `graphmoglow prepare`.
        from . import skeleton as sk
        from .prepare import PrepareConfig, read_clips

        if skeleton.name not in sk.PRESETS:
            raise InputFileError(path, f"BVH input needs a preset skeleton; the model's is {skeleton.name!r}")
        (clip,) = read_clips(path, PrepareConfig(sources=[str(path)], out="", skeleton=skeleton.name, fps=fps))
        return clip.features[None], clip.origin[None], {"source": "bvh", "fps": fps}
    seq = load_sequence(path)
    return seq.clips, seq.origin, seq.header


# --- command line ----------------------------------------------------------------------------


def add_reconstruct_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="trained model (graphmoglow train)")
    p.add_argument("--input", required=True,
                   help="sequence .npz (clips with NaN where missing, or complete clips + --mask), a prepared "
                        "split .npz, or a .bvh (resampled to the model's fps)")
    p.add_argument("--mask", default=None,
                   help="hide markers of a complete input for evaluation: none | right_arm | left_leg | "
                        "right_arm+left_leg | randomK | JOINT,...  (default span: the first H frames, as in the "
                        "paper; see --gaps).  The input is kept as ground_truth")
    p.add_argument("--gaps", default=None, help="frames the mask covers: START:END[,...] or random:RATE:MEANLEN")
    p.add_argument("--missing-from-input", action="store_true", help="missing markers = the input's NaN entries")
    p.add_argument("--procedure", choices=PROCEDURES, default="fill",
                   help="fill: forward pass over the observed take + reverse pass (default); paper: generate "
                        "the future from the masked past, reverse it and regenerate the past")
    p.add_argument("--samples", type=int, default=8,
                   help="candidate poses per frame (default 8; 1 = a single sample, 8x faster)")
    p.add_argument("--combine", choices=COMBINE, default="mean",
                   help="with --samples > 1: mean = average of the candidates (default: on the Bandai test set "
                        "it beat best in all 12 model/mask cases, docs/RESULTS.md); best = the candidate that "
                        "matches the observed markers of the frame best")
    p.add_argument("--seed", type=int, default=0, help="random seed (latents, random masks)")
    p.add_argument("--out", required=True, help="output sequence file (.npz)")


def reconstruct_command(args: argparse.Namespace) -> int:
    import json

    from .masks import parse_mask
    from .metrics.errors import hidden_marker_error
    from .sampling import _mask_fill_of, save_sequence
    from .checkpoint import load_checkpoint

    model, info = load_checkpoint(args.checkpoint, map_location="cpu")
    skeleton = Skeleton.from_dict(info["skeleton"])
    meta = info.get("data") or {}
    fps = float(meta.get("fps", 20.0))
    clips, origin, in_header = read_input(args.input, skeleton, fps)
    n, t_len, d = clips.shape
    if d != 3 * skeleton.n_joints + 3:
        raise InputFileError(args.input, f"{d} channels; the checkpoint's skeleton needs {3 * skeleton.n_joints + 3}")
    m = skeleton.n_joints
    nan_mask = np.isnan(clips[..., : 3 * m].reshape(n, t_len, m, 3)).any(-1)
    if nan_mask.any() and not args.missing_from_input:
        raise InputFileError(args.input, f"{int(nan_mask.sum())} markers are NaN; pass --missing-from-input to fill them")
    mask = nan_mask.copy() if args.missing_from_input else np.zeros_like(nan_mask)
    ground_truth = None
    if args.mask:
        setting = parse_mask(args.mask, skeleton, args.gaps)
        extra = setting.build(n, t_len, m, seed=args.seed, default_span=(0, model.history))
        if not nan_mask.any():
            ground_truth = clips.copy()
        mask |= extra
    elif args.gaps:
        raise GraphMoGlowError("--gaps needs --mask (use --mask none to hide every marker in the gaps)")
    if not mask.any():
        raise GraphMoGlowError(f"{args.input}: nothing is missing; give --mask or --missing-from-input")
    t0 = time.perf_counter()
    out = reconstruct(model, clips, mask, args.procedure, args.samples, args.combine, args.seed)
    seconds = time.perf_counter() - t0
    header = {
        "command": "reconstruct",
        "checkpoint": str(Path(args.checkpoint).resolve()),
        "model": getattr(getattr(model, "config", None), "model", None),
        "mask_fill": _mask_fill_of(model),
        "input": str(Path(args.input).resolve()),
        "settings": {k: v for k, v in vars(args).items()},
        "seed": args.seed,
        "skeleton": skeleton.to_dict(),
        "fps": fps,
        "history": model.history,
        "seconds": round(seconds, 3),
        "input_header": in_header if len(json.dumps(in_header)) < 100_000 else {},
    }
    msg = f"reconstructed {int(mask.sum())} missing markers in {n} sequences x {t_len} frames in {seconds:.2f} s"
    if ground_truth is not None:
        err = hidden_marker_error(out, ground_truth, mask, skeleton)
        header["hidden_marker_error_cm"] = err["mean_cm"]
        msg += f"; hidden-marker error {err['mean_cm']:.2f} cm"
    seed_index = np.arange(n)
    save_sequence(args.out, out, mask, np.zeros((n, t_len), bool), seed_index, header,
                  origin=origin, ground_truth=ground_truth)
    print(f"{msg} -> {args.out}")
    return 0
