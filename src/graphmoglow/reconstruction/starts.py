"""`map`'s starts: one rule for fitting a baseline (`fit_baseline`, used by the CLI's start,
`reproduce`'s baseline columns and start, and every experiment), a start spec's parsing, and a
fitted baseline's fill with the precision an anchor metric reads (`fill_start`).

Where it sits: between the baselines (`baselines.make_filler`) and their users (`job`,
`experiment`, experiments/, benchmarks/); the values chosen on validation come from `chosen`.
A fitted Gaussian start is a dict of arrays (`to_arrays`; `baseline_from_arrays` restores it),
so it can travel inside a checkpoint instead of being refitted from a prepared folder.
"""

from __future__ import annotations

import json
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import GraphMoGlowError
from .baselines import BASELINES, Filler, make_filler
from .chosen import BASELINE_PARAMS

#: anchor metric -> the precision a start hands it (`Filler.fill_as`)
PRECISION_OF = {"gaussian": "frame", "joint": "take"}


def fit_baseline(name: str, train: Any, params: Mapping[str, Any] | None = None, val: np.ndarray | None = None,
                 val_mask: np.ndarray | None = None, names: Sequence[str] | None = None) -> Filler:
    """The one rule for fitting a baseline on training features (..., T, D) or clips [(T_i, D)].

    `params` are its constructor's keywords; None = the values chosen on validation
    (`chosen.BASELINE_PARAMS`) where it has some, else the class defaults; ``{}`` = the class
    defaults, whose parameters left None are then chosen on `val` under `val_mask` when given.
    A fixed window wider than the longest training sequence allows is narrowed to it (small
    runs have short training windows).  `names`: the training clips' names, which
    ``style_gaussian`` groups by style (others do not read them)."""
    filler = make_filler(name, **(BASELINE_PARAMS.get(name, {}) if params is None else dict(params)))
    if hasattr(filler, "half_width") and len(getattr(filler, "half_widths", ())) == 1:
        longest = max(len(c) for c in train) if isinstance(train, (list, tuple)) else np.shape(train)[-2]
        filler.half_width = min(filler.half_width, (longest - 1) // 2)
    if name == "style_gaussian":
        return filler.fit(train, names=names)
    return filler.fit(train, val, val_mask) if val is not None else filler.fit(train)


def baseline_from_arrays(name: str, arrays: Mapping[str, np.ndarray]) -> Filler:
    """A fitted Gaussian baseline (``gaussian``, ``st_gaussian``, ``joint_gaussian``, ``style_gaussian``) from its
    `to_arrays` dict, without the training data."""
    filler = make_filler(name)
    if not hasattr(filler, "load_arrays"):
        raise GraphMoGlowError(f"the {name} baseline has no array form; fit it on training data")
    return filler.load_arrays(arrays)


def carried_arrays(start: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The numpy arrays of a fitted start a checkpoint carries (``{"name", "arrays"}``, whose
    arrays may be torch tensors after loading)."""
    return {k: np.asarray(v.cpu().numpy() if hasattr(v, "cpu") else v) for k, v in start["arrays"].items()}


def baseline_from_carried(start: Mapping[str, Any]) -> Filler:
    """The fitted baseline a checkpoint carries (``map_start``, a GapFlow's base), as a filler."""
    return baseline_from_arrays(start["name"], carried_arrays(start))


def parse_start(spec: str) -> tuple[str, dict]:
    """A baseline start NAME[:key=value,...] (values in JSON) -> (name, keyword arguments)."""
    name, _, opts = spec.partition(":")
    if name not in BASELINES:
        raise GraphMoGlowError(f"--map-start {spec!r}: use fill or one of {', '.join(BASELINES)}")
    try:
        kwargs = {k: json.loads(v) for k, v in (o.split("=", 1) for o in opts.split(",") if o)}
    except (ValueError, json.JSONDecodeError):
        raise GraphMoGlowError(f"--map-start {spec!r}: options are key=value[,key=value]") from None
    return name, kwargs


def baseline_start(spec: str, data_dir: str | None, clips: np.ndarray, hidden: np.ndarray,
                   precision: str | None = None) -> tuple[np.ndarray, Any]:
    """A baseline fill (NAME[:key=value,...]) fitted on the training clips of `data_dir`, and
    the precision the anchor metric `precision` reads (`fill_start`; None: none returned)."""
    from ..data import load_prepared

    name, kwargs = parse_start(spec)
    if not data_dir:
        raise GraphMoGlowError(f"--map-start {name} is fitted on training data: give --data DIR (a prepared folder), "
                               "or --map-start fill")
    if precision == "gaussian" and not make_filler(name, **kwargs).has_precision:
        raise GraphMoGlowError(f"--map-start {name} has no precision for the gaussian anchor: "
                               "use st_gaussian or joint_gaussian")
    if precision == "joint" and not make_filler(name, **kwargs).has_take_precision:
        raise GraphMoGlowError(f"--map-start {name} has no joint precision for the joint anchor: "
                               "use joint_gaussian or style_gaussian")
    data = load_prepared(data_dir)
    filler = fit_baseline(name, data.clips("train"), kwargs, names=data.clip_names("train"))
    return fill_start(filler, np.where(np.isnan(clips), 0.0, clips), hidden, precision)


def fill_start(filler: Filler, clips: np.ndarray, hidden: np.ndarray, metric: str | None) -> tuple[np.ndarray, Any]:
    """A fitted baseline's fill of `clips` under `hidden`, and the precision anchor metric
    `metric` reads ("gaussian": per frame; "joint": of the whole take; None or "euclidean":
    none, None returned)."""
    return filler.fill_as(clips, hidden, PRECISION_OF.get(metric))
