"""The reconstruction engine, `reconstruct`: arrays in, arrays out, on the model's device and in
its dtype, for the three procedures (``fill``, ``paper``: `sequential`; ``map``: `map_optimise`).

Where it sits: under the job (`job.reconstruct_file`), `reproduce` (`experiment`), the demo and
the experiments; above `sequential`, `map_optimise` and `map_config`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import GraphMoGlowError
from ..features import n_joints_of
from ..sampling import placement
from .sequential import _poses, sequential_fill

PROCEDURES = ("fill", "paper", "map", "gap")
COMBINE = ("best", "mean")
#: candidate poses per frame of ``fill`` / ``paper`` (and ``map``'s fill start) by default
FILL_SAMPLES = 8


def reconstruct(
    model: Any,
    clips: np.ndarray,
    hidden: np.ndarray,
    procedure: str = "fill",
    samples: int | None = None,
    combine: str = "mean",
    seed: int = 0,
    start: np.ndarray | None = None,
    map_config: Any = None,
    start_precision: Any = None,
    extras: dict | None = None,
    density: Any = None,
    experts: Any = None, styles: Any = None,
) -> np.ndarray:
    """Fill the hidden markers of clips (N, T, D) cm; hidden (N, T, M) True = missing.

    Arguments:
        model: a MotionFlow; the work runs on its device and in its dtype.
        clips: (N, T, D) features, cm (NaN at hidden entries is fine).
        hidden: (N, T, M) bool, True = missing (to fill).
        procedure: ``fill``, ``paper``, ``map`` or, for a GapFlow, ``gap`` (`reconstruction`'s docstring).
        samples: candidate poses per frame (1 = a single sample), or the draws ``gap`` averages;
            None: `FILL_SAMPLES`, or `chosen.GAP_SAMPLES` for ``gap``.
        combine: with ``samples > 1``, ``mean`` of the candidates or the ``best`` one.
        seed: seeds the latent draws; the same seed gives the same output.
        start: ``map`` only: (N, T, D) the fill to start from (default: the ``fill`` procedure).
        map_config: ``map`` only: a `MapConfig` (None: `map_config.chosen_map_config(model)`).
        start_precision: ``map`` only: what the anchor metric reads -- for "gaussian" the start's
            `baselines.FramePrecision`, for "joint" its `baselines.TakePrecision` (a Gaussian
            start's ``fill_as(clips, hidden, "frame" | "take")``; `starts.fill_start`).
        extras: a dict that ``gap`` fills with ``spread`` (N, T, M), the fill's uncertainty (cm),
            and ``map`` with ``map_bf16``, whether its batches ran in bf16 (small ones run fp32), and
            ``map_filled_by``, each take's expert (None: the model), ``map_style_gain`` the gate's gains.
        density: ``map`` only: the `density.MapDensity` to ascend in place of the model's own
            likelihood (`density.density_for`: a reversed-direction model, an expert).
        experts, styles: ``map`` only: `experts.StyleExperts`, each take's picked style (`experts.fill_by_style`;
            interior takes, `experts.interior_styles`, gated by ``map_config.style_gate``).

    Returns a copy of `clips` (float32, float64 for a float64 model) in which only the hidden
    pose entries are replaced (observed values and controls are bit-identical).
    """
    if procedure not in PROCEDURES:
        raise GraphMoGlowError(f"unknown procedure {procedure!r}; choose {', '.join(PROCEDURES)}")
    if combine not in COMBINE:
        raise GraphMoGlowError(f"unknown combine {combine!r}; choose {', '.join(COMBINE)}")
    if samples is None:
        from .chosen import GAP_SAMPLES

        samples = GAP_SAMPLES if procedure == "gap" else FILL_SAMPLES
    if samples < 1:
        raise GraphMoGlowError("--samples must be >= 1")
    _, _, np_dtype = placement(model)
    clips = np.asarray(clips, dtype=np_dtype)
    hidden = np.asarray(hidden, dtype=bool)
    n, t_len, d = clips.shape
    m = n_joints_of(d)
    h = model.history
    if hidden.shape != (n, t_len, m):
        raise GraphMoGlowError(f"hidden has shape {hidden.shape}; expected {(n, t_len, m)}")
    is_gap = getattr(model.config, "model", None) == "gapflow"
    if is_gap != (procedure == "gap"):
        raise GraphMoGlowError("procedure gap needs a GapFlow checkpoint (graphmoglow train-gap)" if not is_gap else
                               f"a GapFlow fills with procedure gap, not {procedure}")
    if t_len <= h and not is_gap:
        raise GraphMoGlowError(f"sequences have {t_len} frames; reconstruction needs more than the history of {h}")
    unmasked_nan = np.isnan(clips[..., : 3 * m].reshape(n, t_len, m, 3)).any(-1) & ~hidden
    if unmasked_nan.any() or np.isnan(clips[..., 3 * m :]).any():
        raise GraphMoGlowError("NaN values outside the mask (or in the controls); mark them missing")
    if procedure == "gap":
        from .gapfill import gap_fill

        filled, spread = gap_fill(model, clips, hidden, samples, seed)
        if extras is not None:
            extras["spread"] = spread
        return filled
    if procedure != "map":
        return sequential_fill(model, clips, hidden, procedure, samples, combine, seed)
    return _map(model, clips, hidden, samples, combine, seed, start, map_config, start_precision, extras, density,
                experts, styles)


def _map(model: Any, clips: np.ndarray, hidden: np.ndarray, samples: int, combine: str, seed: int,
         start: np.ndarray | None, map_config: Any, start_precision: Any, extras: dict | None = None,
         density: Any = None, experts: Any = None, styles: Any = None) -> np.ndarray:
    from .experts import fill_by_style, gate_styles, interior_styles
    from .map_config import chosen_map_config
    from .map_optimise import map_impute

    map_config = map_config or chosen_map_config(model)
    if experts is not None and (styles is None or density is not None):
        raise GraphMoGlowError("style experts need each take's style (styles=) and the model's own density")
    if start_precision is None and map_config.uses_precision:
        how = "take" if map_config.anchor_metric == "joint" else "frame"
        raise GraphMoGlowError(
            f"map's {map_config.anchor_metric} anchor (the chosen setting) needs a Gaussian start and its precision: "
            f"start, start_precision = make_filler('joint_gaussian').fit(train).fill_as(clips, hidden, {how!r}) "
            f"(fill_with_{'joint_' if how == 'take' else ''}precision); "
            "or map_config=chosen_map_config(model, anchor_metric='euclidean')")
    if start is None:
        start = sequential_fill(model, clips, hidden, "fill", samples, combine, seed)
    observed = clips.copy()
    _poses(observed)[hidden] = 0.0  # never read: the hidden entries come from `start`
    _, _, np_dtype = placement(model)
    start = np.asarray(start, dtype=np_dtype)
    ran_bf16 = []

    def run(flow: Any, rows: Any, precision: Any) -> np.ndarray:
        part, report = map_impute(flow, observed[rows], hidden[rows], start[rows], map_config, start_precision=precision)
        ran_bf16.append(report.bf16)
        return part

    if experts is not None:
        picked, gain = interior_styles(styles, hidden), None
        if map_config.style_gate == "typicality":
            picked, gain = gate_styles(experts, picked, start, hidden, map_config.style_gate_margin)
        filled = fill_by_style(run, experts, picked, len(clips), start_precision)
        if extras is not None:
            extras["map_filled_by"] = experts.filled_by(picked)
            extras["map_style_gain"] = gain
    else:
        filled = run(model if density is None else density, slice(None), start_precision)
    if extras is not None:
        extras["map_bf16"] = any(ran_bf16)
    out = clips.copy()
    _poses(out)[hidden] = _poses(filled)[hidden]
    return out
