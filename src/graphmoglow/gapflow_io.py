"""GapFlow checkpoints: the `checkpoint` format (marker, version) with ``kind: gapflow``.

A file holds the GapFlow config, the skeleton, the standardisation, the weights and an ``info``
dict (training config, step, validation errors, wall time, CPU); a run's ``last.pt`` also holds
the optimiser and the run state for ``train-gap --resume``.  `load_gapflow` reads any of them (a
shipped copy too, weights stored in bfloat16 by `export_gapflow`); a file of the other kind, or a
damaged one, is a user error naming the file.  Writes are atomic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from .atomic import save_with
from .checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, read_checkpoint, resolve_checkpoint
from .errors import InputFileError
from .gapflow import GapFlow, GapFlowConfig, build_gapflow
from .io.reading import reason
from .skeleton import Skeleton

KIND = "gapflow"


def is_gapflow(ckpt: dict) -> bool:
    return isinstance(ckpt, dict) and ckpt.get("kind") == KIND


def save_gapflow(path: Path, model: GapFlow, info: dict, optimizer: Optional[dict] = None,
                 run: Optional[dict] = None, dtype: torch.dtype = torch.float32) -> None:
    """Write `model` (weights of the coupling and context networks in `dtype`) atomically."""
    weights = {k: (v.to(dtype) if v.is_floating_point() and (".net." in k or k.startswith("context.")) else v)
               for k, v in model.state_dict().items()}
    ckpt = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, "kind": KIND,
            "gapflow_config": model.config.to_dict(), "skeleton": model.skeleton.to_dict(),
            "mean": model.mean.double().cpu().tolist(), "std": model.std.double().cpu().tolist(),
            "model": weights, "info": info, "optimizer": optimizer, "run": run,
            "base_start": getattr(model, "base_start", None),
            "torch_rng": torch.get_rng_state()}
    save_with(path, lambda tmp: torch.save(ckpt, tmp))


def _model_from(ckpt: dict, path: Path) -> GapFlow:
    if not is_gapflow(ckpt):
        raise InputFileError(path, "is a checkpoint of an autoregressive model (MG/SMG/STMG), not a GapFlow")
    try:
        config = {"mean_head": False, **ckpt["gapflow_config"]}  # files written before the head existed have none
        model = build_gapflow(GapFlowConfig.from_dict(config), Skeleton.from_dict(ckpt["skeleton"]),
                              np.asarray(ckpt["mean"], dtype=np.float64), np.asarray(ckpt["std"], dtype=np.float64))
        model.load_state_dict({k: (v.float() if v.is_floating_point() else v) for k, v in ckpt["model"].items()})
    except (KeyError, RuntimeError, TypeError, ValueError, AttributeError) as e:
        raise InputFileError(path, f"GapFlow checkpoint does not match its config ({reason(e)})") from None
    for k, v in model.state_dict().items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise InputFileError(path, f"checkpoint weight {k!r} holds NaN/inf (a damaged file?)")
    if model.config.base != "none":
        start = ckpt.get("base_start")
        if not isinstance(start, dict) or not isinstance(start.get("arrays"), dict):
            raise InputFileError(path, f"GapFlow with base {model.config.base} carries no fitted base")
        attach_base(model, start)
    return model


def attach_base(model: GapFlow, start: dict) -> None:
    """Give `model` its base filler from ``{"name", "arrays"}`` (a fitted baseline's compact arrays)."""
    from .reconstruction.starts import baseline_from_arrays, carried_arrays

    arrays = carried_arrays(start)
    model.base_start = {"name": start["name"], "arrays": {k: torch.as_tensor(v) for k, v in arrays.items()}}
    model.base_filler = baseline_from_arrays(start["name"], arrays)


def load_gapflow(path: str | Path, map_location: Any = "cpu") -> tuple[GapFlow, dict]:
    """(model in eval mode, info) of a GapFlow checkpoint or shipped name; info has ``path``."""
    path = resolve_checkpoint(path)
    ckpt = read_checkpoint(path, map_location)
    model = _model_from(ckpt, path)
    model.eval()
    info = dict(ckpt.get("info") or {})
    info["path"] = str(path)
    return model, info


def load_model(path: str | Path, map_location: Any = "cpu") -> tuple[Any, dict]:
    """(model in eval mode, info) of any checkpoint: a GapFlow (`load_gapflow`, its info given the
    keys of `checkpoint.load_checkpoint`'s: skeleton, data, mean, std, step, map_start, path) or an
    autoregressive flow (`checkpoint.load_checkpoint`).  The file is read once."""
    from .checkpoint import loaded, placement_of

    path = resolve_checkpoint(path)
    ckpt = read_checkpoint(path, map_location)
    if not is_gapflow(ckpt):
        return loaded(ckpt, path, map_location)
    model = _model_from(ckpt, path).to(placement_of(map_location))
    model.eval()
    meta = dict(ckpt.get("info") or {})
    info = {"kind": KIND, "skeleton": ckpt["skeleton"], "mean": ckpt["mean"], "std": ckpt["std"],
            "step": meta.get("step"), "data": meta.get("data") or {}, "map_settings": None, "map_start": None,
            "gapflow": meta, "path": str(path)}
    return model, info


def load_gapflow_run(path: Path) -> tuple[GapFlow, dict, dict]:
    """(model, optimiser state, run state) of a run's ``last.pt``, RNG restored."""
    ckpt = read_checkpoint(path)
    model = _model_from(ckpt, path)
    if ckpt.get("optimizer") is None or ckpt.get("run") is None:
        raise InputFileError(path, "holds no optimiser / run state (a shipped copy?); it cannot be resumed")
    torch.set_rng_state(ckpt["torch_rng"])
    return model, ckpt["optimizer"], ckpt["run"]


def export_gapflow(src: str | Path, dst: str | Path, extra_info: Optional[dict] = None) -> dict:
    """A shippable copy of a GapFlow checkpoint: weights of the networks in bfloat16, no
    optimiser; `extra_info` added to its info.  Returns size and step."""
    model, info = load_gapflow(src)
    info.pop("path", None)
    info.update(extra_info or {})
    save_gapflow(Path(dst), model, info, dtype=torch.bfloat16)
    return {"bytes": Path(dst).stat().st_size, "step": info.get("step")}
