"""Sequence files: what `generate` and `reconstruct` write and `evaluate`, `render`, `export` read.

The format (docs/FORMATS.md, "Sequence files") is an npz with

* ``clips`` float32 (N, T, D): features in cm, the prepared layout (NaN where missing);
* ``mask`` bool (N, T, M): True where a marker was *hidden* from the model (in Python this
  array is called ``hidden`` everywhere: one name, one polarity);
* ``generated`` bool (N, T): frames the model produced;
* ``seed_index`` int64 (N,): the distinct seed window each row continues -- rows that reuse a
  window (samples of one history, or windows reused because more seeds were asked for than
  the data has) share it; reconstruct writes one per input row;
* ``origin`` float64 (N, 3): world root (x, z, theta) at frame 0;
* ``ground_truth`` float32 (N, T, D), optional: the real motion of the same frames;
* ``header``: a 0-d str array holding the JSON built by `sequence_header`.

Any npz with a (N, T, 3M+3) ``clips`` array reads too (MoGlow's files, prepared splits); its
missing fields get neutral defaults, and a header-less prepared split takes its skeleton and
fps from the folder's ``meta.json``.

Where it sits: the file boundary of the jobs (`sampling`, `reconstruct`, `evaluate`, `viz`,
`export`); a damaged or inconsistent file raises `InputFileError` here (via `io.reading`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..atomic import save_npz
from ..errors import GraphMoGlowError, InputFileError
from ..features import n_joints_of
from ..masks import mask_from_nans
from ..skeleton import PRESETS, Skeleton
from .reading import finite_number, read_npz, reason

#: Frame rate (fps) assumed where neither a file's header nor a checkpoint records one
#: (MoGlow's and the prepared sets' rate).
FALLBACK_FPS = 20.0


@dataclass
class SequenceData:
    """The contents of a sequence file.

    Arguments:
        clips: (N, T, D) float32 features, cm, prepared layout (NaN where missing).
        hidden: (N, T, M) bool, True where a marker was hidden / missing (the file's ``mask``).
        generated: (N, T) bool, frames produced by the model.
        seed_index: (N,) int64, the distinct seed window (or input row) each row comes from.
        origin: (N, 3) float64 root (x, z, theta) at frame 0.
        ground_truth: (N, T, D) float32 or None.
        header: the JSON header as a dict ({} for plain MoGlow npz files).
        path: the file it came from.
    """

    clips: np.ndarray
    hidden: np.ndarray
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
        """The header's frame rate, else `FALLBACK_FPS`."""
        return float(self.header.get("fps", FALLBACK_FPS))


def sequence_header(
    command: str,
    skeleton: Skeleton,
    fps: float,
    *,
    model: Any = None,
    checkpoint: str | Path | None = None,
    seed: int | None = None,
    settings: Mapping[str, Any] | None = None,
    **extra: Any,
) -> dict:
    """The JSON header of a sequence file (every writer builds it here).

    Arguments:
        command: what wrote the file (``"generate"``, ``"reconstruct"``, ``"reproduce"``, ``"demo"``).
        skeleton: the clips' skeleton (stored as ``Skeleton.to_dict()``).
        fps: the clips' frame rate.
        model: the flow that produced the motion; records its kind (``model``), ``mask_fill``
            (how hidden history markers were replaced), ``history`` (H) and the torch version.
        checkpoint: the checkpoint it came from (stored as an absolute path).
        seed: the random seed of the run.
        settings: the job's options (e.g. ``dataclasses.asdict`` of its config).
        extra: further JSON-ready fields, stored after the ones above in the order given.
    """
    header: dict[str, Any] = {"command": command}
    if checkpoint is not None:
        header["checkpoint"] = str(Path(checkpoint).resolve())
    if model is not None:
        import torch

        config = getattr(model, "config", None)
        header["model"] = getattr(config, "model", None)
        header["mask_fill"] = str(getattr(config, "mask_fill", "unknown"))
        header["history"] = int(model.history)
        header["torch"] = torch.__version__
    if settings is not None:
        header["settings"] = dict(settings)
    if seed is not None:
        header["seed"] = int(seed)
    header["skeleton"] = skeleton.to_dict()
    header["fps"] = float(fps)
    header.update(extra)
    return header


def save_sequence(
    path: str | Path,
    clips: np.ndarray,
    hidden: np.ndarray,
    generated: np.ndarray,
    seed_index: np.ndarray,
    header: dict,
    origin: np.ndarray | None = None,
    ground_truth: np.ndarray | None = None,
    filled: np.ndarray | None = None,
    spread: np.ndarray | None = None,
) -> None:
    """Write a sequence file atomically (an existing file survives a failure).

    Arguments are the fields of `SequenceData` (``hidden`` is stored as ``mask``); float
    arrays are stored as float32 (``origin`` float64, zeros if None).  `filled` (N, T, M)
    bool, written by ``reconstruct``: the entries it filled (every other value is the input's).
    `spread` (N, T, M) float, written by ``reconstruct --procedure gap``: the fill's uncertainty per
    filled marker (cm, the RMS distance of the model's draws from the fill; 0 where observed).
    """
    n, t, d = clips.shape
    m = n_joints_of(d)
    if hidden.shape != (n, t, m) or generated.shape != (n, t) or seed_index.shape != (n,):
        raise ValueError(f"sequence arrays disagree: clips {clips.shape}, hidden {hidden.shape}, generated {generated.shape}")
    arrays: dict[str, Any] = {
        "clips": clips.astype(np.float32, copy=False),
        "mask": hidden.astype(bool, copy=False),
        "generated": generated.astype(bool, copy=False),
        "seed_index": seed_index.astype(np.int64, copy=False),
        "origin": (np.zeros((n, 3)) if origin is None else origin).astype(np.float64, copy=False),
        "header": np.array(json.dumps(header)),
    }
    if ground_truth is not None:
        arrays["ground_truth"] = ground_truth.astype(np.float32, copy=False)
    if filled is not None:
        if filled.shape != (n, t, m):
            raise ValueError(f"filled has shape {filled.shape}; expected {(n, t, m)}")
        arrays["filled"] = filled.astype(bool, copy=False)
    if spread is not None:
        if spread.shape != (n, t, m):
            raise ValueError(f"spread has shape {spread.shape}; expected {(n, t, m)}")
        arrays["fill_spread_cm"] = spread.astype(np.float32, copy=False)
    save_npz(path, **arrays)


def _check_header(path: Path, header: Any, n_joints: int) -> dict:
    """The header if it is usable: a JSON object whose ``fps`` (if any) is a positive number and
    whose ``skeleton`` (if any) parses and has `n_joints` joints; else `InputFileError`."""
    if not isinstance(header, dict):
        raise InputFileError(path, f"header is JSON {type(header).__name__}, expected an object")
    if "fps" in header:
        fps = header["fps"]
        if not finite_number(fps) or fps <= 0:
            raise InputFileError(path, f"header: fps {repr(fps)[:40]} is not a positive number")
    if "skeleton" in header:
        try:
            skel = Skeleton.from_dict(header["skeleton"])
        except (GraphMoGlowError, AttributeError, IndexError) as e:
            raise InputFileError(path, f"header: {reason(e) if not isinstance(e, GraphMoGlowError) else e}") from None
        if skel.n_joints != n_joints:
            raise InputFileError(path, f"header: skeleton {skel.name} has {skel.n_joints} joints, 'clips' has {n_joints}")
    return header


def _prepared_header(path: Path, n_joints: int) -> dict:
    """Skeleton and fps of a prepared split (``DIR/test.npz`` beside ``DIR/meta.json``), so
    that header-less prepared files render and export with their own joint names."""
    meta_path = path.parent / "meta.json"
    if not meta_path.exists():
        return {}
    try:
        meta = json.loads(meta_path.read_text())
        header = {"skeleton": meta["skeleton"], "fps": float(meta["fps"]), "source": str(meta_path)}
        return _check_header(path, header, n_joints)
    except (OSError, GraphMoGlowError, KeyError, TypeError, ValueError):
        return {}  # not a prepared folder's meta (or a damaged one): behave as for any plain npz


def _real(path: Path, name: str, a: np.ndarray, dtype: Any) -> np.ndarray:
    """`a` as `dtype` if its values are real numbers (or booleans for a bool `dtype`)."""
    kinds = "biuf" if dtype is bool else "iu" if np.issubdtype(dtype, np.integer) else "iuf"
    if a.dtype.kind not in kinds:
        raise InputFileError(path, f"{name!r} has dtype {a.dtype}; expected {np.dtype(dtype).name}")
    return np.asarray(a, dtype=dtype)


def _check_inf(path: Path, clips: np.ndarray, hidden: np.ndarray, generated: np.ndarray) -> None:
    """inf in `clips` (N, T, D) only in generated frames or on hidden markers (model output)."""
    inf = np.isinf(clips)
    if not inf.any():
        return
    n, t, d = clips.shape
    m = hidden.shape[-1]
    produced = np.broadcast_to(generated[:, :, None], inf.shape).copy()
    produced[..., : 3 * m] |= np.repeat(hidden, 3, axis=-1)
    bad = inf & ~produced
    if bad.any():
        i, f, c = (int(v) for v in np.argwhere(bad)[0])
        raise InputFileError(path, f"'clips' holds inf at sequence {i}, frame {f}, channel {c}: an input value "
                                   "(not a generated frame or a hidden marker); NaN marks a missing marker")


def load_sequence(path: str | Path) -> SequenceData:
    """Read a sequence file, or any npz with a (N, T, 3M+3) ``clips`` array (MoGlow's files,
    prepared splits): missing fields get neutral defaults (hidden from NaNs, nothing generated,
    one seed window per row).  A damaged or inconsistent file raises `InputFileError`.  NaN in
    ``clips`` is a missing marker; inf is allowed only where a model wrote the value (a
    generated frame or a hidden marker: a diverged model's output still reads, and evaluate
    reports it), so inf in an input value, or NaN/inf in ``origin``, is an error."""
    path = Path(path)
    z = read_npz(path, what="sequence file (npz)")  # FileNotFoundError passes through
    if "clips" not in z:
        raise InputFileError(path, f"no 'clips' array (found: {', '.join(z) or 'nothing'})")
    clips = _real(path, "clips", z["clips"], np.float32)
    if clips.ndim == 2:
        clips = clips[None]
    if clips.ndim != 3:
        raise InputFileError(path, f"'clips' has shape {clips.shape}; expected (N, T, 3M+3)")
    try:
        m = n_joints_of(clips.shape[-1])
    except ValueError as e:
        raise InputFileError(path, str(e)) from None
    n, t, _ = clips.shape
    if n == 0 or t == 0:
        raise InputFileError(path, f"'clips' has shape {clips.shape}: no sequences or no frames")
    hidden = _real(path, "mask", z["mask"], bool) if "mask" in z else mask_from_nans(clips)
    generated = _real(path, "generated", z["generated"], bool) if "generated" in z else np.zeros((n, t), bool)
    seed_index = _real(path, "seed_index", z["seed_index"], np.int64) if "seed_index" in z else np.arange(n)
    origin = _real(path, "origin", z["origin"], np.float64) if "origin" in z else np.zeros((n, 3))
    gt = _real(path, "ground_truth", z["ground_truth"], np.float32) if "ground_truth" in z else None
    header: Any = {}
    if "header" in z:
        if z["header"].dtype.kind not in "US":
            raise InputFileError(path, f"header has dtype {z['header'].dtype}; expected a JSON string")
        try:
            header = json.loads(str(z["header"]))
        except (json.JSONDecodeError, RecursionError) as e:
            raise InputFileError(path, f"header is not JSON ({reason(e)})") from None
        header = _check_header(path, header, m)
    if not header:
        header = _prepared_header(path, m)
    if hidden.shape != (n, t, m) or generated.shape != (n, t) or origin.shape != (n, 3):
        raise InputFileError(path, f"mask/generated/origin shapes {hidden.shape}/{generated.shape}/{origin.shape} do not match clips {clips.shape}")
    if seed_index.shape != (n,):
        raise InputFileError(path, f"seed_index has shape {seed_index.shape}; expected ({n},)")
    if gt is not None and gt.shape != clips.shape:
        raise InputFileError(path, f"ground_truth {gt.shape} does not match clips {clips.shape}")
    _check_inf(path, clips, hidden, generated)
    if not np.isfinite(origin).all():
        raise InputFileError(path, "'origin' holds NaN/inf")
    if gt is not None and np.isinf(gt).any():
        raise InputFileError(path, "'ground_truth' holds inf")
    return SequenceData(clips, hidden, generated, seed_index, origin, gt, header, str(path))
