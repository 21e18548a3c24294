"""Autoregressive generation under a control path (paper Sec. III-C).

`generate` is the engine: it takes a trained flow (the model API in docs/FORMATS.md), seed
histories of H real frames, per-frame controls for the frames to generate and optional
``hidden`` seed markers (True = hidden from the model), and runs ``model.sample_step`` one
frame at a time with *all* samples of all seeds in one batch, the recurrent state carried
explicitly, on the model's device and in its dtype.  The job `generate_file`
(`GenerateConfig`; ``graphmoglow generate`` is a thin front on it) picks the seeds from a
prepared split or a file (`seeds.cut_seeds`), builds the controls (`graphmoglow.controls`)
and the hidden markers (`graphmoglow.masks`) and writes a sequence file
(`graphmoglow.io.sequence`).

Missing markers (paper protocol): hidden seed markers are zeroed before the model sees
them; the model replaces them according to its ``mask_fill`` setting (see
`graphmoglow.models`) before they condition anything.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import GraphMoGlowError, InputFileError
from .features import n_joints_of
from .io.sequence import FALLBACK_FPS, load_sequence, save_sequence, sequence_header
from .precision import add_precision_arguments, resolve_precision
from .seeds import SeedSet, cut_seeds  # noqa: F401 (SeedSet: re-exported)
from .skeleton import Skeleton

if TYPE_CHECKING:
    import torch


# --- generation --------------------------------------------------------------------------


def placement(model: Any) -> tuple[torch.device, torch.dtype, np.dtype]:
    """Where a flow computes: the device and dtype of its ``mean`` buffer, plus the numpy
    dtype its inputs are converted to (float64 for a float64 model, else float32).

    Generation and reconstruction build every tensor with these, so that nothing is left on
    the CPU for a GPU model or silently rounded to float32 for a float64 one.
    """
    import torch

    ref = model.mean
    return ref.device, ref.dtype, np.dtype(np.float64 if ref.dtype == torch.float64 else np.float32)


def to_numpy(x: torch.Tensor, dtype: np.dtype) -> np.ndarray:
    """A CPU numpy array of `x` in `dtype` (a copy unless `x` already is one on the CPU)."""
    import torch

    return x.to("cpu", torch.float64 if dtype == np.float64 else torch.float32).numpy()


def generate(
    model: Any,
    seeds: np.ndarray,
    controls: np.ndarray,
    frames: int,
    samples: int = 1,
    temperature: float = 1.0,
    hidden: np.ndarray | None = None,
    seed: int = 0,
    seed_index: np.ndarray | None = None,
    bone_limit_cm: float = 0.0,
    redraws: int = 8,
    reference_bone_cm: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Continue each seed history for `frames` frames, `samples` times, in one batch.

    Arguments:
        model: a MotionFlow (``history``, ``mean``, ``initial_state``, ``sample_step``); the
            work runs on its device and in its dtype.
        seeds: (S, H, D) real frames in cm (pose + control), H = ``model.history``.
        controls: (S, frames, 3) controls of the frames to generate (cm/frame, rad/frame).
        frames: number of frames to generate.
        samples: samples per seed; row ``i * samples + k`` is sample k of seed i.
        temperature: standard deviation of the latent Gaussian (1 = the model's density).
        hidden: (S, H, M) or (S * samples, H, M) bool, True = marker hidden from the model.
        seed: seeds the latent draws; the same seed gives the same output.
        seed_index: (S,) the distinct seed window each seed is (seeds cut from the same
            window share it); default 0..S-1, every seed its own window.
        bone_limit_cm: the redraw rule (0 = off, the raw model): a generated frame with a bone
            more than this far from its length in the seed (`bone_rule.seed_bone_lengths`) is drawn
            again from fresh latents, up to `redraws` times; the draw with the smallest
            deviation is kept, and if even that one breaks the limit its bones are set to the
            seed's lengths along the chain (directions kept).  A sampling rule, not the model:
            the output counts its firings.
        reference_bone_cm: (B,) lengths for bones the seed does not show (hidden markers);
            None: such bones are not checked.

    Returns:
        ``clips`` (S * samples, H + frames, D) with the true seed values in the first H
        frames (float32, float64 for a float64 model), ``hidden`` (S * samples, H + frames, M)
        bool (hidden seed markers), ``generated`` (S * samples, H + frames) bool and
        ``seed_index`` (S * samples,) int64 (`seed_index` of each row's seed): the fields of a
        sequence file; and ``redrawn_frames`` (frames the rule drew again), ``redraws`` (draws
        it made) and ``projected_frames`` (frames whose bones it set), all 0 with the rule off.
    """
    import torch

    device, dtype, np_dtype = placement(model)
    seeds, controls, window, m = _checked_inputs(model, seeds, controls, frames, seed_index, np_dtype)
    s, h, _ = seeds.shape
    b = s * samples
    rep = np.repeat(np.arange(s), samples)
    full_hidden = _full_hidden(hidden, rep, s, samples, h, frames, m)
    buf = _start_buffer(seeds, controls, rep, full_hidden, frames, np_dtype)
    any_hidden = bool(full_hidden.any())

    gen = torch.Generator().manual_seed(int(seed))
    x = torch.as_tensor(buf, device=device, dtype=dtype)
    # The model API's history_mask is True = observed: the negation of `hidden`.
    history_mask = torch.as_tensor(~full_hidden, device=device)
    rule = None
    if bone_limit_cm > 0:
        from .bone_rule import BoneRule, seed_bone_lengths

        ref = seed_bone_lengths(buf[:, :h], full_hidden[:, :h], model.skeleton, reference_bone_cm)
        rule = BoneRule(model.skeleton, torch.as_tensor(ref, device=device, dtype=dtype), bone_limit_cm, redraws)
    _unroll(model, x, history_mask if any_hidden else None, rule, gen, temperature, h, frames)
    out = to_numpy(x, np_dtype).copy()
    out[:, :h] = seeds[rep]  # the true seed values, hidden markers included (see `hidden`)
    generated = np.zeros((b, h + frames), dtype=bool)
    generated[:, h:] = True
    return {"clips": out, "hidden": full_hidden, "generated": generated, "seed_index": window[rep],
            "redrawn_frames": rule.fired if rule else 0, "redraws": rule.draws if rule else 0,
            "projected_frames": rule.projected if rule else 0}


def _checked_inputs(model: Any, seeds: np.ndarray, controls: np.ndarray, frames: int, seed_index: np.ndarray | None,
                    np_dtype: np.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """`generate`'s seeds (S, H, D) and controls in `np_dtype`, its seed index (S,) and the
    number of joints M, after checking that their shapes agree with each other and the model."""
    seeds = np.asarray(seeds, dtype=np_dtype)
    s, h, d = seeds.shape
    m = n_joints_of(d)
    if h != model.history:
        raise GraphMoGlowError(f"seeds have {h} frames; the model needs its history of {model.history}")
    controls = np.asarray(controls, dtype=np_dtype)
    if controls.shape != (s, frames, 3):
        raise GraphMoGlowError(f"controls have shape {controls.shape}; expected {(s, frames, 3)}")
    window = np.arange(s, dtype=np.int64) if seed_index is None else np.asarray(seed_index, dtype=np.int64)
    if window.shape != (s,):
        raise GraphMoGlowError(f"seed_index has shape {window.shape}; expected ({s},)")
    return seeds, controls, window, m


def _full_hidden(hidden: np.ndarray | None, rep: np.ndarray, s: int, samples: int, h: int, frames: int,
                 m: int) -> np.ndarray:
    """(S * samples, H + frames, M) bool: `hidden` (of the S seeds, or of every row) on the H
    seed frames, nothing hidden on the frames to generate."""
    b = len(rep)
    full_hidden = np.zeros((b, h + frames, m), dtype=bool)
    if hidden is not None:
        hidden = np.asarray(hidden, dtype=bool)
        hidden = hidden[rep] if hidden.shape[0] == s and samples > 1 else hidden
        if hidden.shape != (b, h, m):
            raise GraphMoGlowError(f"hidden has shape {hidden.shape}; expected {(b, h, m)} or {(s, h, m)}")
        full_hidden[:, :h] = hidden
    return full_hidden


def _start_buffer(seeds: np.ndarray, controls: np.ndarray, rep: np.ndarray, full_hidden: np.ndarray, frames: int,
                  np_dtype: np.dtype) -> np.ndarray:
    """(S * samples, H + frames, D): each row's seed frames, then zeros for the poses to
    generate under the controls they follow."""
    b = len(rep)
    _, h, d = seeds.shape
    m = full_hidden.shape[-1]
    buf = np.zeros((b, h + frames, d), dtype=np_dtype)
    buf[:, :h] = seeds[rep]
    buf[:, h:, 3 * m :] = controls[rep]
    # Hidden seed markers are zeroed so that nothing of them can reach the model even if a
    # model ignored the mask; the model then fills them as its mask_fill says.
    pose = buf[:, :h, : 3 * m].reshape(b, h, m, 3)
    pose[full_hidden[:, :h]] = 0.0
    return buf


def _unroll(model: Any, x: torch.Tensor, history_mask: torch.Tensor | None, rule: Any, gen: torch.Generator,
            temperature: float, h: int, frames: int) -> None:
    """Fill the poses of frames H..H + frames - 1 of `x` (B, H + frames, D) in place, one
    ``model.sample_step`` at a time with the recurrent state carried; `history_mask` (True =
    observed; None: nothing hidden) conditions the steps whose history still holds seed
    frames, and `rule` (a `bone_rule.BoneRule`, or None) may redraw each new pose."""
    import torch

    b, m = x.shape[0], n_joints_of(x.shape[-1])
    device, dtype = x.device, x.dtype
    model.eval()
    with torch.inference_mode():
        state = model.initial_state(b)
        for t in range(h, h + frames):
            # Draw z ourselves from a seeded CPU generator (scaled by the temperature, then
            # moved to the model's device) so that the output depends only on `seed`, not on
            # the global torch RNG, and every device draws the same latents.
            z = (torch.randn(b, 3 * m, generator=gen, dtype=dtype) * temperature).to(device)
            hm = history_mask[:, t - h : t] if history_mask is not None and t - h < h else None
            new_pose, new_state = model.sample_step(x[:, t - h : t], x[:, t, 3 * m :], state, 1.0, hm, z)
            if rule is not None:
                new_pose, new_state = rule.apply(model, x[:, t - h : t], x[:, t, 3 * m :], state, hm,
                                                 new_pose, new_state, gen, temperature)
            x[:, t, : 3 * m], state = new_pose, new_state


# --- the job ---------------------------------------------------------------------------------


@dataclass
class GenerateConfig:
    """Everything ``graphmoglow generate`` does, as one value; `generate_file` runs it.

    Arguments:
        checkpoint: trained model (``graphmoglow train``'s ``best.pt`` / ``last.pt``).
        out: sequence file (.npz) to write.
        data: prepared data folder whose `split` provides the seeds, or
        seed_file: npz with ``clips`` (N, >= H, D) whose first H frames are the seeds
            (exactly one of `data` and `seed_file`).
        split: split of `data` to seed from.
        frames: frames to generate after the H seed frames.
        seeds: seed windows (None: every non-overlapping window of every long-enough clip;
            windows are reused, in the same order, if more are asked for).
        samples: samples per seed.
        temperature: standard deviation of the latent Gaussian.
        control: ``data`` (each seed clip's own controls; clips shorter than H + frames are
            skipped) or a synthetic path for `graphmoglow.controls.make_control`.
        mask: markers hidden in the seed history (a setting of `graphmoglow.masks.parse_mask`).
        gaps: frames of the seed the mask covers (``--gaps`` syntax; None: all H).
        seed: random seed of the latents and random masks; same seed, same output.
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (`graphmoglow.train.pick_device`).
        foot_lock: pin the feet of the generated frames during detected contacts
            (`graphmoglow.footlock`; the raw model output is what the paper's tables measure).
        precision: ``auto`` (bf16 where the device runs it natively), ``fp32`` or ``bf16``
            (`graphmoglow.precision`); the header records what ran.
        bone_limit_cm: `generate`'s bone rule (0 = off: the raw model, as the paper's tables
            measure it).  Default 3 cm, chosen on validation with the shipped STMG (1,000
            sequences x 100 frames: no bone off by more than 5 cm, against 30 sequences off by
            more than 50 cm without it); the header counts its firings.
    """

    checkpoint: str
    out: str
    data: str | None = None
    seed_file: str | None = None
    split: str = "test"
    frames: int = 100
    seeds: int | None = None
    samples: int = 1
    temperature: float = 1.0
    control: str = "data"
    mask: str = "none"
    gaps: str | None = None
    seed: int = 0
    device: str = "cpu"
    foot_lock: bool = False
    precision: str = "auto"
    bone_limit_cm: float = 3.0

    def check(self) -> None:
        """One-line errors for options that cannot work together."""
        if (self.data is None) == (self.seed_file is None):
            raise GraphMoGlowError("give exactly one of --data and --seed-file")
        if self.frames < 1 or self.samples < 1:
            raise GraphMoGlowError("--frames and --samples must be >= 1")
        if self.seeds is not None and self.seeds < 1:
            raise GraphMoGlowError("--seeds must be >= 1")
        if not self.bone_limit_cm >= 0:
            raise GraphMoGlowError("--bone-limit must be >= 0 cm (0 = off)")


def generate_file(cfg: GenerateConfig) -> Path:
    """Load the model, cut the seeds, build controls and hidden markers, generate and write
    the sequence file `cfg.out` (returned); its header records what was done."""
    from .checkpoint import load_checkpoint
    from .controls import make_control
    from .masks import parse_mask
    from .train import pick_device

    cfg.check()
    dev = pick_device(cfg.device)
    model, info = load_checkpoint(cfg.checkpoint, map_location=dev)
    precision = resolve_precision(cfg.precision, dev)
    model.set_bf16(precision == "bf16")
    skeleton = Skeleton.from_dict(info["skeleton"])
    fps = float((info.get("data") or {}).get("fps", FALLBACK_FPS))
    h = int(model.history)
    setting = parse_mask(cfg.mask, skeleton, cfg.gaps)  # fail fast on a bad option
    use_data_control = cfg.control == "data"
    length = h + cfg.frames if use_data_control else h

    origins = names = None
    if cfg.data is not None:
        from .data import load_prepared

        prepared = load_prepared(cfg.data)
        clips = prepared.clips(cfg.split)
        origins = prepared.clip_origins(cfg.split)
        names = list(prepared.clip_names(cfg.split))
        fps = float(prepared.fps)
        source = f"{cfg.data} ({cfg.split})"
        if prepared.skeleton.n_joints != skeleton.n_joints:
            raise GraphMoGlowError(f"{cfg.data}: skeleton {prepared.skeleton.name} does not match the checkpoint's {skeleton.name}")
    else:
        seq = load_sequence(cfg.seed_file)
        if np.isnan(seq.clips).any():
            raise InputFileError(cfg.seed_file, "seed frames contain NaN; use graphmoglow reconstruct for missing markers")
        clips = list(seq.clips)
        origins = seq.origin
        source = cfg.seed_file
    if clips and clips[0].shape[-1] != 3 * skeleton.n_joints + 3:
        raise GraphMoGlowError(f"{source}: {clips[0].shape[-1]} channels, the checkpoint expects {3 * skeleton.n_joints + 3}")
    # Synthetic controls need only the H seed frames, but seeds stay as far apart as with
    # data control so that both settings draw from the same places.
    seeds = cut_seeds(clips, length, cfg.seeds, origins, names, source, stride=h + cfg.frames)
    s = len(seeds.windows)
    if use_data_control:
        control = seeds.windows[:, h:, -3:]
        ground_truth = np.repeat(seeds.windows, cfg.samples, axis=0)
    else:
        control = np.broadcast_to(make_control(cfg.control, cfg.frames, fps), (s, cfg.frames, 3))
        ground_truth = None

    b = s * cfg.samples
    hidden = setting.build(b, h, skeleton.n_joints, seed=cfg.seed, default_span=(0, h))
    t0 = time.perf_counter()
    # seed_index names the distinct seed *window*: rows that reuse a window share it, so
    # diversity is measured over every sample of a history.
    out = generate(model, seeds.windows[:, :h], control, cfg.frames, cfg.samples, cfg.temperature, hidden, cfg.seed,
                   seed_index=seeds.window_index, bone_limit_cm=cfg.bone_limit_cm,
                   reference_bone_cm=(info.get("data") or {}).get("bone_length_cm"))
    extra: dict = {}
    rep = np.repeat(np.arange(s), cfg.samples)
    if cfg.foot_lock:
        from .footlock import foot_lock

        locked, lock = foot_lock(out["clips"], skeleton, fps, origin=seeds.origin[rep])
        locked[:, :h] = out["clips"][:, :h]  # the seed is real motion: only generated frames change
        out["clips"], extra["foot_lock"] = locked, lock.summary()
    seconds = time.perf_counter() - t0
    header = sequence_header(
        "generate", skeleton, fps, model=model, checkpoint=info["path"], seed=cfg.seed, settings=asdict(cfg),
        source=source, seeds=seeds.report, seed_clips=seeds.names, seed_starts=seeds.start.tolist(),
        seconds=round(seconds, 3), precision=precision,
        bone_rule={"limit_cm": cfg.bone_limit_cm, "redrawn_frames": out["redrawn_frames"], "redraws": out["redraws"],
                   "projected_frames": out["projected_frames"]},
        non_finite_sequences=int((~np.isfinite(out["clips"])).any(axis=(1, 2)).sum()), **extra,
    )
    save_sequence(cfg.out, out["clips"], out["hidden"], out["generated"], out["seed_index"], header,
                  origin=seeds.origin[rep], ground_truth=ground_truth)
    return Path(cfg.out)


# --- command line ----------------------------------------------------------------------------


def add_generate_arguments(p: argparse.ArgumentParser) -> None:
    d = GenerateConfig
    p.add_argument("--checkpoint", required=True, help="trained model (graphmoglow train)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="prepared data folder whose split provides the seeds")
    src.add_argument("--seed-file", help="npz with 'clips' (N, >= H, D): seeds = its first H frames")
    p.add_argument("--split", default=d.split, help=f"split of --data to seed from (default {d.split})")
    p.add_argument("--frames", type=int, default=d.frames, help=f"frames to generate after the seed (default {d.frames})")
    p.add_argument("--seeds", type=int, default=d.seeds,
                   help="number of seed windows (default: every non-overlapping window of every "
                        "long-enough clip; windows are reused if more are asked for)")
    p.add_argument("--samples", type=int, default=d.samples, help=f"samples per seed (default {d.samples})")
    p.add_argument("--temperature", type=float, default=d.temperature,
                   help=f"latent standard deviation (default {d.temperature:g})")
    p.add_argument("--control", default=d.control,
                   help="data | straight[:SPEED] | circle[:RADIUS[:SPEED]] | sine[:AMP[:PERIOD[:SPEED]]] | "
                        "FILE.csv (SPEED cm/s, RADIUS/AMP cm, PERIOD s; CSV rows: sideways, forward cm/frame, "
                        "rotational rad/frame).  'data' (default) uses the seed clip's own controls; clips "
                        "shorter than history + frames are skipped (counted in the header)")
    p.add_argument("--mask", default=d.mask,
                   help="markers hidden in the seed history: none | right_arm | left_leg | "
                        "right_arm+left_leg | randomK (random4) | JOINT,JOINT,...  Hidden markers are zeroed "
                        "and the model replaces them as its mask_fill config says before they condition "
                        "anything: 'zero' (default) = 0 cm in the root frame of their frame (the paper's "
                        "protocol: the markers simply read as absent, at the root), 'mean' = the training mean "
                        "(0 after the model's standardisation).  The output header records which")
    p.add_argument("--gaps", default=d.gaps,
                   help="frames of the seed the mask applies to: START:END[,...] or random:RATE:MEANLEN "
                        "(default: all seed frames)")
    p.add_argument("--seed", type=int, default=d.seed, help="random seed (latents, random masks); same seed, same output")
    p.add_argument("--device", default=d.device, help=f"auto | cpu | cuda | cuda:N (default {d.device})")
    p.add_argument("--foot-lock", action="store_true", default=d.foot_lock,
                   help="pin the feet of the generated frames during detected contacts (two-bone IK)")
    p.add_argument("--bone-limit", dest="bone_limit_cm", type=float, default=d.bone_limit_cm,
                   help=f"cm: a generated frame with a bone further than this from its seed length is drawn again "
                        f"(up to 8 times), then set to the seed's lengths; 0 = the raw model (default {d.bone_limit_cm})")
    add_precision_arguments(p, d.precision)
    p.add_argument("--out", required=True, help="output sequence file (.npz)")


def generate_command(args: argparse.Namespace) -> int:
    from .cli import config_from_args

    cfg = config_from_args(GenerateConfig, args)
    path = generate_file(cfg)
    seq = load_sequence(path)
    head, r = seq.header, seq.header["seeds"]
    b = len(seq.clips)
    if head["non_finite_sequences"]:
        print(f"warning: {head['non_finite_sequences']} of {b} sequences contain non-finite values")
    seconds = head["seconds"]
    print(
        f"generated {b} sequences x {cfg.frames} frames ({r['seeds']} seeds x {cfg.samples} samples) in {seconds:.2f} s "
        f"({1000 * seconds / cfg.frames:.1f} ms/frame); clips too short: {r['clips_too_short']} of {r['clips']}, "
        f"seed windows reused: {r['seeds_reused']}; mask {cfg.mask}: {int(seq.hidden.sum())} hidden markers -> {path}"
    )
    return 0
