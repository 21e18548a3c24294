"""The reconstruction job: `ReconstructConfig` + `reconstruct_file` (load the model and the
input, hide markers, fill them, write a sequence file) and ``graphmoglow reconstruct``, a thin
front on it.

Where it sits: on top of `engine.reconstruct`; reads inputs through `io.sequence` and
`prepare.read_clips` (BVH); `map`'s settings are the chosen ones (`chosen.chosen_settings`,
the checkpoint's info first) with ``--map-set key=value`` on top; its start is fitted by
`starts.baseline_start`.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import GraphMoGlowError, InputFileError
from ..io.sequence import FALLBACK_FPS, load_sequence, save_sequence, sequence_header
from ..precision import add_precision_arguments, resolve_precision
from ..skeleton import Skeleton
from .chosen import GAP_SAMPLES, MAP_START
from .density import density_for
from .engine import COMBINE, FILL_SAMPLES, PROCEDURES, reconstruct
from .guard import guard_map_fill
from .map_config import MapConfig, chosen_map_config, map_field_names


def read_input(path: str | Path, skeleton: Skeleton, fps: float) -> tuple[np.ndarray, np.ndarray, dict, Skeleton]:
    """clips (N, T, D), origin (N, 3), the input's header and the take's skeleton from a .npz
    or .bvh file.  A BVH is read in the model's preset with the take's joints matched by role
    (`skeleton.for_source`: CMU, iClone takes for a Bandai model), else as whichever preset it is
    (`skeleton.PRESETS`); a model without a preset skeleton reads its own only."""
    path = Path(path)
    if path.suffix.lower() == ".bvh":
        # The same reader, joint selection, unit detection and features as `graphmoglow prepare`.
        from .. import skeleton as sk
        from ..prepare import PrepareConfig, read_clips

        if skeleton.name not in sk.PRESETS:
            raise InputFileError(path, f"BVH input needs a preset skeleton; the model's is {skeleton.name!r}")
        try:  # the model's own preset, its joints matched by role where the take is of another skeleton
            (clip,) = read_clips(path, PrepareConfig(sources=[str(path)], out="", skeleton=skeleton.name, fps=fps))
        except GraphMoGlowError:
            (clip,) = read_clips(path, PrepareConfig(sources=[str(path)], out="", skeleton="auto", fps=fps))
        return clip.features[None], clip.origin[None], {"source": "bvh", "fps": fps}, clip.skeleton
    seq = load_sequence(path)
    return seq.clips, seq.origin, seq.header, skeleton


def parse_map_sets(items: Any) -> dict:
    """``--map-set`` items ``key=value`` (values in JSON, as ``train --set``) -> `MapConfig` fields."""
    from ..config import _parse_value

    allowed = [f for f in map_field_names() if f not in ("bf16", "progress")]
    out = {}
    for item in items or ():
        key, eq, value = str(item).partition("=")
        if not eq or key.strip() not in allowed:
            raise GraphMoGlowError(f"--map-set expects key=value with key one of {', '.join(allowed)}; got {item!r}")
        out[key.strip()] = _parse_value(value.strip())
    return out


@dataclass
class ReconstructConfig:
    """Everything ``graphmoglow reconstruct`` does, as one value; `reconstruct_file` runs it.

    Arguments:
        checkpoint: trained model (``graphmoglow train``), a path or a shipped name.
        input: sequence .npz (NaN where missing, or complete clips + `mask`), a prepared split
            .npz, or a .bvh (resampled to the model's fps).
        out: sequence file (.npz) to write.
        mask: markers to hide in a complete input for evaluation (a setting of
            `graphmoglow.masks.parse_mask`; the input is kept as ground truth); None: none.
        gaps: frames `mask` covers (``--gaps`` syntax; None: the first H frames, as in the paper).
        missing_from_input: the input's NaN markers are missing (filled) too.
        procedure: ``auto`` (default: ``map`` where the checkpoint carries its start or `data`
            is given, else ``fill``, said in one line), ``fill``, ``paper`` or ``map``
            (`reconstruction`'s docstring).
        samples: candidate poses per frame (None: the procedure's, `FILL_SAMPLES` / `chosen.GAP_SAMPLES`).
        combine: ``mean`` or ``best`` of the candidates.
        seed: random seed of the latents and random masks.
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (`graphmoglow.train.pick_device`).
        map_start: ``map``: ``fill`` or a baseline NAME[:key=value,...] (`baselines.BASELINES`)
            fitted on the training split of `data`; default `chosen.MAP_START`, the start the
            chosen settings were chosen from, which a shipped model carries fitted (on its own
            training split), so that it needs no `data`.
        data: prepared folder whose training split fits a baseline start (refits the carried one).
        map_set: ``map``: ``key=value`` items, `MapConfig` fields over the chosen settings
            (the checkpoint's own, else its kind's: `chosen.chosen_settings`).
        precision: ``auto`` (bf16 where the device runs it natively), ``fp32`` or ``bf16``
            (`graphmoglow.precision`); the header records what ran.
        foot_lock: pin the feet in detected contacts afterwards (`footlock`; leg markers may move: the header says how far).
        bvh: also write the filled take (its first sequence) as BVH here.
    """

    checkpoint: str
    input: str
    out: str
    mask: str | None = None
    gaps: str | None = None
    missing_from_input: bool = False
    procedure: str = "auto"
    samples: int | None = None
    combine: str = "mean"
    seed: int = 0
    device: str = "cpu"
    map_start: str = MAP_START
    data: str | None = None
    map_set: list[str] = field(default_factory=list)
    precision: str = "auto"
    foot_lock: bool = False
    bvh: str | None = None


def _hidden_of(cfg: ReconstructConfig, clips: np.ndarray, skeleton: Skeleton, history: int):
    """(hidden, ground truth or None): the input's NaNs (with `missing_from_input`) and `cfg.mask`."""
    from ..masks import mask_from_nans, parse_mask

    n, t_len, _ = clips.shape
    nan_hidden = mask_from_nans(clips)
    if nan_hidden.any() and not cfg.missing_from_input:
        raise InputFileError(cfg.input, f"{int(nan_hidden.sum())} markers are NaN; pass --missing-from-input to fill them")
    hidden = nan_hidden.copy() if cfg.missing_from_input else np.zeros_like(nan_hidden)
    ground_truth = None
    if cfg.mask:
        setting = parse_mask(cfg.mask, skeleton, cfg.gaps)
        extra = setting.build(n, t_len, skeleton.n_joints, seed=cfg.seed, default_span=(0, history))
        if cfg.gaps and not extra.any() and cfg.mask != "none":
            raise GraphMoGlowError(f"--gaps {cfg.gaps}: no gap falls inside the take, which has {t_len} frames "
                                   f"(0-{t_len - 1} at the model's fps)")
        if not nan_hidden.any():
            ground_truth = clips.copy()
        hidden |= extra
    elif cfg.gaps:
        raise GraphMoGlowError("--gaps needs --mask (use --mask none to hide every marker in the gaps)")
    if not hidden.any():
        raise GraphMoGlowError(f"{cfg.input}: nothing is missing; give --mask or --missing-from-input")
    return hidden, ground_truth


def resolve_procedure(cfg: ReconstructConfig, info: dict) -> str:
    """``auto`` -> ``gap`` for a GapFlow; for an autoregressive flow ``map`` where it has a start
    without refitting (the checkpoint carries one, or `cfg.data` is given), else ``fill`` (said in
    one line); other values as they are, if the checkpoint's kind runs them."""
    import sys

    gapflow = info.get("kind") == "gapflow"
    if cfg.procedure == "auto" and gapflow:
        return "gap"
    if gapflow != (cfg.procedure == "gap") and cfg.procedure != "auto":
        raise GraphMoGlowError(f"--procedure {cfg.procedure} needs " + (
            "an MG/SMG/STMG checkpoint; a GapFlow fills with --procedure gap (or auto)" if gapflow else
            "a GapFlow checkpoint (graphmoglow train-gap, or the shipped gapflow-bandai2)"))
    if cfg.procedure != "auto":
        return cfg.procedure
    if info.get("map_start") or cfg.data or cfg.map_start == "fill":
        return "map"
    print("reconstruct: procedure fill (this checkpoint carries no map start; give --data DIR, a prepared "
          "folder, for map, the better fill)", file=sys.stderr, flush=True)
    return "fill"


def _carried_start(cfg: ReconstructConfig, info: dict) -> dict | None:
    """The start the checkpoint carries, where `map` takes it: the default `map_start` and no `data`."""
    return info.get("map_start") if cfg.map_start == MAP_START and not cfg.data else None


def _map_inputs(cfg: ReconstructConfig, map_cfg: MapConfig, clips: np.ndarray, hidden: np.ndarray, info: dict):
    """`map`'s start, the precision its anchor reads (None, None: start from ``fill``) and each
    take's style as a style-mixture start picked it (None where the start is no mixture): the
    start the checkpoint carries (default `map_start`, no `data`), else fitted on `data`."""
    from .experts import picked_styles
    from .starts import baseline_from_carried, baseline_start, fill_start

    metric = map_cfg.anchor_metric if map_cfg.uses_precision else None
    carried = _carried_start(cfg, info)
    if carried:
        filler = baseline_from_carried(carried)
        start, precision = fill_start(filler, np.where(np.isnan(clips), 0.0, clips), hidden, metric)
        return start, precision, picked_styles(filler)
    if cfg.map_start != "fill":
        return (*baseline_start(cfg.map_start, cfg.data, clips, hidden, precision=metric), None)
    if map_cfg.uses_precision:
        raise GraphMoGlowError(f"map's {map_cfg.anchor_metric} anchor (--map-set anchor_metric={map_cfg.anchor_metric}) "
                               "needs a Gaussian --map-start and --data; with --map-start fill use "
                               "--map-set anchor_metric=euclidean")
    return None, None, None


def _map_flows(model: Any, info: dict, map_cfg: MapConfig, styles: Any, dev: Any) -> tuple[Any, Any]:
    """(the density `map` ascends, the checkpoint's style experts) -- the experts, and the model's own
    density, where it carries some, the setting is on and the start is its style mixture (`styles`)."""
    from .experts import experts_apply, experts_of

    density = density_for(model, map_cfg, dev)
    if not experts_apply(map_cfg, model, density, styles):
        return density, None
    experts = experts_of(model, info)
    return (None, experts) if experts is not None else (density, None)


def _styles_header(styles: Any, experts: Any, filled_by: Any = None, gain: Any = None) -> dict:
    """The header's record of the style the mixture start picked per take, the expert that filled
    it ("model": the checkpoint's own flow), the gate's gain (the expert's typicality minus the
    model's, nats per pose coordinate; None: not judged) -- the first 100 takes -- and the styles
    whose experts could fill; nothing where the start is no mixture."""
    if styles is None:
        return {}
    out = {"map_styles": [s or "every clip" for s in styles][:100],
           "map_filled_by": [s or "model" for s in (filled_by or [None] * len(styles))][:100],
           "map_style_experts": sorted(experts.styles) if experts is not None else []}
    if gain is not None:
        out["map_style_gain"] = [None if not np.isfinite(g) else round(float(g), 4) for g in gain[:100]]
    return out


def _back_to_take(out: np.ndarray, clips: np.ndarray, hidden: np.ndarray, prop: Any, skeleton: Skeleton) -> np.ndarray:
    """A fill in the model's proportions back in the take's; observed values and controls are
    the input's, bit for bit."""
    from ..retarget import BoneMap, bones_from_model, from_model

    m = skeleton.n_joints
    out = bones_from_model(out, clips, hidden, skeleton, prop) if isinstance(prop, BoneMap) else from_model(out, prop, m)
    out[..., : 3 * m] = np.where(np.repeat(hidden, 3, axis=-1), out[..., : 3 * m], clips[..., : 3 * m])
    out[..., 3 * m :] = clips[..., 3 * m :]
    return out


def _to_model_proportions(clips: np.ndarray, hidden: np.ndarray, take_skel: Skeleton, skeleton: Skeleton,
                          model: Any, info: dict, source: str):
    """The take in the model's proportions (`retarget`), and what brings a fill back."""
    from .. import retarget

    same = take_skel.name == skeleton.name and take_skel.source_names in (None, skeleton.source_names, skeleton.names)
    reference = retarget.reference_bones_of(model, info, estimate=not same)
    if reference is None:  # the model's own skeleton and no stored lengths to compare with
        return clips, retarget.Proportions(1.0, np.zeros(0), np.zeros(0))
    if not same:  # another skeleton: every bone at the model's length, the torso's conventions aligned
        mean = model.mean.detach().cpu().double().numpy()
        bm = retarget.fit_bones(clips, hidden, skeleton, reference, mean[: skeleton.pose_dim].reshape(-1, 3))
        retarget.check_bones(bm, source)
        work = retarget.bones_to_model(clips, hidden, skeleton, bm)
        retarget.check_typical(work, hidden, mean, model.std.detach().cpu().double().numpy(), skeleton, source)
        return work, bm
    prop = retarget.fit(clips, hidden, skeleton, reference, same_skeleton=same)
    if not prop.identity:
        retarget.check(prop, source)
    return retarget.to_model(clips, prop, skeleton.n_joints), prop


def reconstruct_file(cfg: ReconstructConfig) -> Path:
    """Load the model and the input, hide `cfg.mask` (and/or take the input's NaNs), fill
    them and write the sequence file `cfg.out` (returned); with a ground truth the header
    holds the hidden-marker error (``hidden_marker_error_cm``)."""
    import json

    from ..gapflow_io import load_model
    from ..metrics.errors import hidden_marker_error
    from ..train import pick_device

    dev = pick_device(cfg.device)
    model, info = load_model(cfg.checkpoint, map_location=dev)
    numeric = resolve_precision(cfg.precision, dev)  # what runs: fp32 or bf16
    model.set_bf16(numeric == "bf16")
    skeleton = Skeleton.from_dict(info["skeleton"])
    fps = float((info.get("data") or {}).get("fps", FALLBACK_FPS))
    clips, origin, in_header, take_skel = read_input(cfg.input, skeleton, fps)
    n, t_len, d = clips.shape
    if d != 3 * skeleton.n_joints + 3:
        raise InputFileError(cfg.input, f"{d} channels; the checkpoint's skeleton needs {3 * skeleton.n_joints + 3}")
    hidden, ground_truth = _hidden_of(cfg, clips, skeleton, model.history)
    procedure = resolve_procedure(cfg, info)
    t0 = time.perf_counter()
    work, prop = _to_model_proportions(clips, hidden, take_skel, skeleton, model, info, cfg.input)
    map_cfg = start = precision = styles = None
    if procedure == "map":
        map_cfg = chosen_map_config(model, info, **parse_map_sets(cfg.map_set), bf16=numeric == "bf16", progress=True)
        start, precision, styles = _map_inputs(cfg, map_cfg, work, hidden, info)
    elif cfg.map_set:
        raise GraphMoGlowError(f"--map-set acts on --procedure map; this run's procedure is {procedure}")
    samples = cfg.samples if cfg.samples is not None else (GAP_SAMPLES if procedure == "gap" else FILL_SAMPLES)  # as the engine
    extras: dict = {}
    density, experts = _map_flows(model, info, map_cfg, styles, dev) if procedure == "map" else (None, None)
    out = reconstruct(model, work, hidden, procedure, samples, cfg.combine, cfg.seed, start, map_cfg, precision, extras,
                      density, experts, styles if experts else None)
    out, guard_report = guard_map_fill(model, info, map_cfg, hidden, out, start) if procedure == "map" else (out, None)
    spread = extras.get("spread")
    if spread is not None and not prop.identity:
        spread = spread / prop.scale
    if not prop.identity:
        out = _back_to_take(out, clips, hidden, prop, skeleton)
    extra: dict = {"procedure_run": procedure, "samples_run": samples, "skeleton_of_take": take_skel.name}
    if spread is not None:
        extra["fill_spread_cm"] = round(float(spread[hidden].mean()), 4)
    if not prop.identity:
        extra["retarget"] = prop.summary()
    if procedure == "map":  # what ran: the --map-set values over the checkpoint's / kind's chosen ones
        extra["map"] = {k: v for k, v in asdict(map_cfg).items() if k != "progress"}
        extra["map"]["bf16_ran"] = bool(extras.get("map_bf16", False))  # small batches run fp32
        extra["map_start_from"] = "checkpoint" if _carried_start(cfg, info) else (cfg.data or "fill")
        extra["ood_guard"] = guard_report
        extra.update(_styles_header(styles, experts, extras.get("map_filled_by"), extras.get("map_style_gain")))
    if cfg.foot_lock:
        from ..footlock import foot_lock

        out, lock = foot_lock(out, skeleton, fps, origin=origin)
        extra["foot_lock"] = lock.summary()
    seconds = time.perf_counter() - t0
    header = sequence_header(
        "reconstruct", skeleton, fps, model=model, checkpoint=info["path"], seed=cfg.seed, settings=asdict(cfg),
        input=str(Path(cfg.input).resolve()), seconds=round(seconds, 3), precision=numeric,
        input_header=in_header if len(json.dumps(in_header)) < 100_000 else {}, **extra,
    )
    if ground_truth is not None:
        err = hidden_marker_error(out, ground_truth, hidden, skeleton)
        header["hidden_marker_error_cm"] = err["mean_cm"]
        header["per_joint_error_cm"] = {k: v for k, v in err["per_joint_cm"].items() if v is not None}
    # Every input row is its own seed window.
    save_sequence(cfg.out, out, hidden, np.zeros((n, t_len), bool), np.arange(n), header,
                  origin=origin, ground_truth=ground_truth, filled=hidden, spread=spread)
    if cfg.bvh:
        from ..export import sequence_to_bvh
        from ..io.bvh import write_bvh

        if not np.isfinite(out[0]).all():
            raise GraphMoGlowError(f"{cfg.out}: the fill is not finite; no BVH written")
        write_bvh(cfg.bvh, sequence_to_bvh(out[0], take_skel, fps, origin=None if origin is None else origin[0]),
                  precision=8)
    return Path(cfg.out)


# --- command line ----------------------------------------------------------------------------


def add_reconstruct_arguments(p: argparse.ArgumentParser) -> None:
    d = ReconstructConfig
    p.add_argument("--checkpoint", required=True, help="trained model (graphmoglow train), a path or a shipped name")
    p.add_argument("--input", required=True,
                   help="sequence .npz (clips with NaN where missing, or complete clips + --mask), a prepared "
                        "split .npz, or a .bvh (resampled to the model's fps)")
    p.add_argument("--mask", default=d.mask,
                   help="hide markers of a complete input for evaluation: none | right_arm | left_leg | "
                        "right_arm+left_leg | randomK | JOINT,...  (default span: the first H frames, as in the "
                        "paper; see --gaps).  The input is kept as ground_truth")
    p.add_argument("--gaps", default=d.gaps, help="frames the mask covers: START:END[,...] or random:RATE:MEANLEN")
    p.add_argument("--missing-from-input", action="store_true", default=d.missing_from_input,
                   help="missing markers = the input's NaN entries")
    p.add_argument("--procedure", choices=("auto", *PROCEDURES), default=d.procedure,
                   help=f"auto: map where the checkpoint carries its start (the shipped models do) or --data is "
                        f"given, else fill; fill: forward pass over the observed take + reverse pass; paper: "
                        f"generate the future from the masked past, reverse it and regenerate the past; map: the "
                        f"hidden entries that maximise the take's exact likelihood, from --map-start "
                        f"(default {d.procedure})")
    p.add_argument("--samples", type=int, default=d.samples,
                   help=f"candidate poses per frame, or draws a gap fill averages (default: fill {FILL_SAMPLES}, "
                        f"gap {GAP_SAMPLES})")
    p.add_argument("--combine", choices=COMBINE, default=d.combine,
                   help=f"with --samples > 1: mean = average of the candidates; best = the candidate that matches "
                        f"the observed markers of the frame best (default {d.combine})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"random seed (latents, random masks; default {d.seed})")
    p.add_argument("--device", default=d.device, help=f"auto | cpu | cuda | cuda:N (default {d.device})")
    p.add_argument("--map-start", default=d.map_start,
                   help=f"map: start from a baseline NAME[:key=value,...] fitted on --data's training split, or from "
                        f"the fill procedure (fill); default {d.map_start}")
    p.add_argument("--data", default=d.data, help="prepared folder: its training split fits the --map-start baseline "
                                                 "(optional with a checkpoint that carries its start)")
    run_fields = ", ".join(f for f in map_field_names() if f not in ("bf16", "progress"))
    p.add_argument("--map-set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"map: one setting over the chosen ones (repeatable; values in JSON): {run_fields} "
                        f"(graphmoglow.reconstruction.MapConfig; e.g. --map-set steps=50 --map-set workers=2)")
    p.epilog = ("map settings not given by --map-set are the ones chosen on validation for the checkpoint "
                "(a checkpoint may carry its own) or else for its model kind: graphmoglow.reconstruction.chosen.")
    p.add_argument("--foot-lock", action="store_true", default=d.foot_lock,
                   help="pin the feet during detected contacts afterwards (two-bone IK; graphmoglow.footlock)")
    p.add_argument("--bvh", default=d.bvh, help="also write the filled take (first sequence) as BVH")
    add_precision_arguments(p, d.precision)
    p.add_argument("--out", required=True, help="output sequence file (.npz)")


def _styles_line(header: dict) -> str:
    """One line on the style experts of a run: how many takes each expert filled, and how many
    picked a style with an expert but kept the model (a gap at the take's edge, or the gate)."""
    from collections import Counter

    styles, by = header["map_styles"], header.get("map_filled_by", [])
    used = Counter(f for f in by if f != "model")
    kept = sum(s in header["map_style_experts"] and f == "model" for s, f in zip(styles, by))
    takes = "the first 100" if len(by) == 100 else str(len(by))  # the header keeps the first 100
    return (f"style experts: {sum(used.values())} of {takes} takes filled by their style's expert"
            + (f" ({', '.join(f'{k} {v}' for k, v in sorted(used.items()))})" if used else "")
            + (f"; {kept} kept the model's weights: a gap at the take's edge, or the expert found the take no "
               "likelier than the model (the gate; --map-set style_gate=off)" if kept else ""))


def reconstruct_command(args: argparse.Namespace) -> int:
    from ..cli import config_from_args

    cfg = config_from_args(ReconstructConfig, args)
    path = reconstruct_file(cfg)
    seq = load_sequence(path)
    n, t_len, _ = seq.clips.shape
    msg = (f"reconstructed {int(seq.hidden.sum())} missing markers in {n} sequences x {t_len} frames "
           f"in {seq.header['seconds']:.2f} s")
    msg += f" ({seq.header.get('procedure_run', cfg.procedure)})"
    if "hidden_marker_error_cm" in seq.header:
        msg += f"; hidden-marker error {seq.header['hidden_marker_error_cm']:.2f} cm"
    print(f"{msg} -> {path}")
    if seq.header.get("per_joint_error_cm"):
        print("per joint (cm): " + ", ".join(f"{k} {v:.2f}" for k, v in seq.header["per_joint_error_cm"].items()))
    guard = seq.header.get("ood_guard") or {}
    if guard.get("fired"):
        unjudged = guard.get("unjudged", 0)
        print(f"out-of-content guard: {guard['fired']} of {guard['takes']} takes look unlike the model's training "
              f"motion (typicality below its validation {guard['quantile']:g}-quantile, {guard['threshold']:.3f} "
              "nats/coordinate"
              + (f"; {unjudged} with nothing to judge by: no frame observed "
                 + ("with its whole history" if guard.get("scored") == "history" else "in full after the first history frames")
                 if unjudged else "")
              + "): they keep map's start, the joint Gaussian's fill (--map-set guard=0: off)")
    if seq.header.get("map_styles") and seq.header.get("map_style_experts"):
        print(_styles_line(seq.header))
    if seq.header.get("retarget"):
        r = seq.header["retarget"]
        if r.get("kind") == "per-bone":
            ratios = r["length_ratio"].values()
            print(f"take of another skeleton ({seq.header['skeleton_of_take']} joints matched by role) retargeted: every "
                  f"bone at the model's length (x{min(ratios):.2f}-{max(ratios):.2f}), the torso's directions aligned "
                  f"(at most {r['max_align_deg']:.0f} degrees, {r['max_align_bone']}), raised {r['lift_cm']:.1f} cm; "
                  "the fill is brought back at the take's bone lengths")
            return 0
        print(f"take of skeleton {seq.header['skeleton_of_take']} scaled by {r['scale']:.3f} to the model's; "
              f"largest bone mismatch after scaling {100 * r['max_bone_mismatch']:.0f} %"
              + (f" ({', '.join(r['mismatched_bones'])})" if r["mismatched_bones"] else ""))
    return 0
