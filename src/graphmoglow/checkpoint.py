"""The checkpoint format: what `train` writes and every other job reads a model back from.

A checkpoint is one ``torch.save`` dict that describes itself (nanoGPT's habit): a format
marker and version, the model and training configs, the skeleton, the standardisation
(mean, std), the step, the weights, and, for a run that can be resumed, the optimiser,
the schedule and the torch / numpy / python RNG states; plus the best validation NLL, a
summary of the data it was trained on and the training wall time.  A shipped copy
(`export_weights`) may also carry ``map_settings``: the `reconstruction.MapConfig` fields chosen on
validation for that model; they travel in `load_checkpoint`'s info, where
`reconstruction.chosen_settings` prefers them to the kind's.  Writes are atomic
(temporary file, then rename).  `load_checkpoint` is how generate, reconstruct, evaluate,
reproduce and the demo get a trained model back.
"""

from __future__ import annotations

import os
import random
from dataclasses import asdict
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from .atomic import save_with
from .errors import GraphMoGlowError, InputFileError
from .io.reading import READ_ERRORS, finite_number, reason
from .models import ModelConfig, MotionFlow, build_model
from .skeleton import Skeleton

CHECKPOINT_FORMAT = "graphmoglow-checkpoint"
CHECKPOINT_VERSION = 1

#: Where shipped models live: the repository's models/ folder (models/README.md is their
#: card); GRAPHMOGLOW_MODELS points elsewhere.
SHIPPED_DIR = Path(os.environ.get("GRAPHMOGLOW_MODELS", Path(__file__).resolve().parents[2] / "models"))


def shipped_models() -> list[str]:
    """Names of the shipped models (``--checkpoint NAME`` without a path)."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.pt")) if SHIPPED_DIR.is_dir() else []


def resolve_checkpoint(name: str | Path) -> Path:
    """A checkpoint path as given, or a shipped model's file for a bare name such as
    ``stmg-bandai2`` (no folder, no suffix, no such file here)."""
    path = Path(name)
    if path.exists() or path.parent != Path(".") or path.suffix:
        return path
    shipped = SHIPPED_DIR / f"{path.name}.pt"
    if shipped.is_file():
        return shipped
    known = ", ".join(shipped_models()) or f"none in {SHIPPED_DIR}"
    raise InputFileError(path, f"no such checkpoint, and no shipped model of that name (shipped: {known})")


def rng_state() -> dict:
    """python, numpy, torch (and CUDA) RNG states, in a form `torch.load(weights_only=True)` reads."""
    np_state = np.random.get_state()
    return {"python": random.getstate(), "numpy": [np_state[0], np_state[1].tolist(), *np_state[2:]],
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []}


def set_rng_state(state: dict) -> None:
    """Restore what `rng_state` returned."""
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n[0], np.asarray(n[1], dtype=np.uint32), *n[2:]))
    torch.set_rng_state(state["torch"].cpu())
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, model: MotionFlow, train_cfg: Any, step: int, opt: Any, sched: Any,
                    best_val: float, data_summary: dict, wall_s: float) -> None:
    """Self-describing checkpoint, written atomically (temp file + rename).  `train_cfg` is a
    `config.TrainConfig`; `opt` / `sched` may be None (a weights-only file)."""
    ckpt = {
        "format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
        "model_config": model.config.to_dict(), "train_config": asdict(train_cfg),
        "skeleton": model.skeleton.to_dict(),
        "mean": model.mean.double().cpu().tolist(), "std": model.std.double().cpu().tolist(),
        "step": step, "model": model.state_dict(),
        "optimizer": opt.state_dict() if opt is not None else None,
        "scheduler": sched.state_dict() if sched is not None else None,
        "rng": rng_state(), "best_val_nll": best_val, "data": data_summary, "wall_s": wall_s,
    }
    save_with(path, lambda tmp: torch.save(ckpt, tmp))


def read_checkpoint(path: str | Path, map_location: Any = "cpu") -> dict:
    """The raw checkpoint dict; a missing, foreign, truncated, bit-flipped or too-new file is a
    user error (`InputFileError` naming the file).  `path` may name a shipped model
    (`resolve_checkpoint`)."""
    path = resolve_checkpoint(path)
    if not path.is_file():
        raise InputFileError(path, "checkpoint not found" if not path.exists() else "is not a file, expected a checkpoint")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except (*READ_ERRORS, RuntimeError) as e:  # torch's zip reader raises RuntimeError, its unpickler UnpicklingError
        raise InputFileError(path, f"not a graphmoglow checkpoint, or a damaged one ({reason(e)})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise InputFileError(path, "not a graphmoglow checkpoint (no format marker)")
    version = ckpt.get("format_version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        raise InputFileError(path, f"checkpoint format_version {version!r} is not an integer")
    if version > CHECKPOINT_VERSION:
        raise InputFileError(path, f"checkpoint format {version} is newer than this graphmoglow")
    return ckpt


def _check_entries(ckpt: dict, path: Path) -> None:
    """The entries `model_from` / `load_checkpoint` read have the right types and finite values."""
    for key in ("model_config", "skeleton", "mean", "std", "model"):
        if key not in ckpt:
            raise InputFileError(path, f"checkpoint has no {key!r} entry")
    for key in ("model_config", "skeleton", "model"):
        if not isinstance(ckpt[key], dict):
            raise InputFileError(path, f"checkpoint entry {key!r} is a {type(ckpt[key]).__name__}, expected a dict")
    for key in ("train_config", "data", "map_settings", "map_start", "ood_guard"):
        if ckpt.get(key) is not None and not isinstance(ckpt[key], dict):
            raise InputFileError(path, f"checkpoint entry {key!r} is a {type(ckpt[key]).__name__}, expected a dict")
    for key in ("mean", "std"):
        try:
            v = np.asarray(ckpt[key], dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as e:
            raise InputFileError(path, f"checkpoint entry {key!r} is not a list of numbers ({reason(e)})") from None
        if v.ndim != 1 or not np.isfinite(v).all():
            raise InputFileError(path, f"checkpoint entry {key!r} is not a list of finite numbers")
    if (np.asarray(ckpt["std"], dtype=np.float64) <= 0).any():
        raise InputFileError(path, "checkpoint entry 'std' has a value <= 0")
    fps = (ckpt.get("data") or {}).get("fps", 20.0)
    if not finite_number(fps) or fps <= 0:
        raise InputFileError(path, f"checkpoint's data fps {repr(fps)[:40]} is not a positive number")
    for k, v in ckpt["model"].items():
        if not isinstance(v, torch.Tensor):
            raise InputFileError(path, f"checkpoint weight {k!r} is a {type(v).__name__}, not a tensor")
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise InputFileError(path, f"checkpoint weight {k!r} holds NaN/inf (a damaged file?)")


def model_from(ckpt: dict, path: Path) -> MotionFlow:
    """Rebuild the model a checkpoint dict describes and load its weights (float32); a
    checkpoint whose entries do not fit each other raises `InputFileError`."""
    _check_entries(ckpt, path)
    try:
        config = ModelConfig.from_dict(ckpt["model_config"])
        skeleton = Skeleton.from_dict(ckpt["skeleton"])
        model = build_model(config, skeleton, np.asarray(ckpt["mean"]), np.asarray(ckpt["std"]))
        state = {k: (v.float() if v.is_floating_point() else v) for k, v in ckpt["model"].items()}
        model.load_state_dict(state, strict=True)
    except (GraphMoGlowError, KeyError, RuntimeError, TypeError, ValueError, AttributeError, IndexError,
            ZeroDivisionError, OverflowError) as e:
        raise InputFileError(path, f"checkpoint does not match its model config: {reason(e) if not isinstance(e, GraphMoGlowError) else ' '.join(str(e).split())}") from None
    return model


def saved_step(path: Path) -> Optional[int]:
    """The step of the checkpoint at `path`, or None if there is no readable one."""
    if not path.exists():
        return None
    try:
        return int(read_checkpoint(path)["step"])
    except GraphMoGlowError:
        return None


def load_checkpoint(path: str | Path, map_location: Any = "cpu") -> tuple[MotionFlow, dict]:
    """(model in eval mode, info) from a checkpoint written by `graphmoglow train`.

    `info`: model_config, train_config, skeleton (dict), mean, std, step, best_val_nll,
    data (meta summary), wall_s, map_settings, map_start, ood_guard and style_experts (None unless
    shipped with them), path.
    A damaged checkpoint, or one whose entries do not fit each other, raises `InputFileError`."""
    path = resolve_checkpoint(path)
    return loaded(read_checkpoint(path, map_location), path, map_location)


def loaded(ckpt: dict, path: Path, map_location: Any = "cpu") -> tuple[MotionFlow, dict]:
    """`load_checkpoint`'s (model in eval mode, info) from a checkpoint dict already read."""
    model = model_from(ckpt, path).to(placement_of(map_location))
    model.eval()
    info = {k: ckpt.get(k) for k in ("model_config", "train_config", "skeleton", "mean", "std", "step",
                                     "best_val_nll", "data", "wall_s", "map_settings", "map_start", "ood_guard",
                                     "style_experts")}
    info["path"] = str(path)
    return model, info


def placement_of(map_location: Any) -> Any:
    """Where a loaded model goes: `map_location` if it names a device, else the CPU."""
    return map_location if isinstance(map_location, (str, torch.device)) else "cpu"


def export_weights(src: str | Path, dst: str | Path, dtype: torch.dtype = torch.bfloat16,
                   inference: Optional[dict] = None, map_settings: Optional[dict] = None,
                   map_start: Optional[dict] = None, data: Optional[dict] = None,
                   ood_guard: Optional[dict] = None, style_experts: Optional[dict] = None) -> dict:
    """A shippable copy of a checkpoint: configs, skeleton, standardisation, step, best
    validation NLL, data summary, wall time and the weights -- no optimiser, schedule or RNG
    state.  The coupling networks' weights (LSTMs, S-GCNs, output layers: ~97 % of the
    parameters) are stored in `dtype`; everything else stays float32, because it cannot be
    rounded: the standardisation (mean ~ 100 cm at bf16's 8 bits is +-0.5 cm; rounding it
    moved the validation NLL from -0.64 to +2.6 nats/dim), ActNorm, the LU 1x1 convolutions and
    the history encoder.  With that split, bf16 changed STMG's / MG's validation NLL by < 1e-3.
    The loader casts everything back to float32.  `inference`: model-config fields that only
    act at inference (``{"mask_fill": "mean"}``) to set in the shipped config.  `map_settings`:
    `reconstruction.MapConfig` fields chosen on validation for this model, kept as ``map_settings``
    (a flat dict of JSON values; `reconstruction.chosen_map_config` checks them where they are
    used, and `reconstruction.map_config.check_map_settings` before shipping).  `map_start`:
    ``{"name": baseline, "arrays": {name: array}}``, a fitted start (its `to_arrays(compact=True)`),
    kept as ``map_start`` so that ``map`` needs no training data; `data`: entries added to the
    data summary (``bone_length_cm``: the training split's bone lengths); `ood_guard`: the
    reference of `map`'s out-of-content guard (`reconstruction.guard.guard_reference`);
    `style_experts`: fine-tuned copies of the flow per style of a style-mixture start, as int8
    deltas from the shipped weights (`reconstruction.experts.pack_experts`).  What is
    not given is kept from `src` (so a shipped file can be re-exported onto itself with a new entry).
    Returns the written file's step, size in bytes and weights dtype."""
    ckpt = read_checkpoint(src)
    allowed = {"mask_fill"}
    if inference and set(inference) - allowed:
        raise GraphMoGlowError(f"only {', '.join(sorted(allowed))} may change on a trained model")
    if map_settings is not None:
        if not isinstance(map_settings, dict) or not all(
                isinstance(k, str) and (v is None or isinstance(v, (bool, int, float, str))) for k, v in map_settings.items()):
            raise GraphMoGlowError("map_settings must be a flat dict of names to numbers / strings")
        if {"bf16", "progress", "batch_size"} & set(map_settings):
            raise GraphMoGlowError("map_settings hold what was chosen on validation, not bf16 / progress / batch_size")
    weights = {k: (v.to(dtype) if v.is_floating_point() and SHIPPED_LOW_PRECISION in k else v)
               for k, v in ckpt["model"].items()}
    out = {k: ckpt.get(k) for k in ("format", "format_version", "model_config", "train_config", "skeleton",
                                     "mean", "std", "step", "best_val_nll", "data", "wall_s")}
    out["model_config"] = {**ckpt["model_config"], **(inference or {})}
    out["map_settings"] = dict(map_settings) if map_settings is not None else ckpt.get("map_settings")
    if map_start is not None:
        if not isinstance(map_start, dict) or not isinstance(map_start.get("name"), str) or not isinstance(
                map_start.get("arrays"), dict):
            raise GraphMoGlowError("map_start must be {'name': baseline, 'arrays': {name: array}}")
        out["map_start"] = {"name": map_start["name"],
                            "arrays": {k: torch.as_tensor(np.asarray(v)) for k, v in map_start["arrays"].items()}}
    else:
        out["map_start"] = ckpt.get("map_start")
    if data:
        out["data"] = {**(out.get("data") or {}), **data}
    if ood_guard is not None and not (isinstance(ood_guard, dict) and isinstance(ood_guard.get("quantiles"), dict)):
        raise GraphMoGlowError("ood_guard must be {'quantiles': {q: typicality}, ...}")
    out["ood_guard"] = ood_guard if ood_guard is not None else ckpt.get("ood_guard")
    if style_experts is not None and not (isinstance(style_experts, dict) and isinstance(style_experts.get("styles"), dict)):
        raise GraphMoGlowError("style_experts must be {'format', 'groups', 'styles': {style: deltas}}")
    out["style_experts"] = style_experts if style_experts is not None else ckpt.get("style_experts")
    out.update(model=weights, optimizer=None, scheduler=None, rng=None,
               weights_dtype=f"{str(dtype).replace('torch.', '')} (coupling networks), float32 (the rest)")
    save_with(Path(dst), lambda tmp: torch.save(out, tmp))
    return {"step": out["step"], "bytes": Path(dst).stat().st_size, "weights_dtype": out["weights_dtype"]}


#: state-dict keys containing this are stored in low precision by `export_weights`
SHIPPED_LOW_PRECISION = ".coupling.net."
