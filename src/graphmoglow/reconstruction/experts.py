"""Style experts: `map` fills each take with the flow fine-tuned on the style its start picks.

Where it sits: a checkpoint whose `map` start is the style mixture (``style_gaussian``,
`baselines/mixture.py`) may carry, under ``style_experts``, one fine-tuned copy of its flow per
style the mixture knows.  The mixture picks a component per take (component 0: no style clearly
more likely); `fill_by_style` runs `map_optimise.map_impute` once per picked style, with that
style's expert, and with the checkpoint's own flow for component 0, for styles without an
expert and for takes with a gap at their first or last frame (`interior_styles`).  The gate
(`gate_styles`, `MapConfig.style_gate`) sends a take back to the model where its expert does not
find the take's observed motion more likely than the model does: a guard against a wrong pick.
The engine (`engine.reconstruct`, called by `job.reconstruct_file` and experiments/gap_table.py)
applies both; `map_impute` knows nothing of styles.

Storage: an expert is its difference from the checkpoint's own weights, per tensor rounded to
int8 with one float32 scale per row (``|error| <= scale / 2 = max|row delta| / 254``, far
below the bfloat16 rounding of the weights themselves), so seven experts cost about a third of
one flow in float32.  Tensors an expert leaves unchanged are not stored.
"""

from __future__ import annotations

import copy
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from ..errors import GraphMoGlowError
from .mirror import mirrored_takes

#: the `style_experts` entry's format name
FORMAT = "style-experts-int8"


def _quantise(delta: torch.Tensor) -> dict[str, torch.Tensor]:
    """`delta` as int8 with one float32 scale per row (dim 0; a vector is one row)."""
    rows = delta.reshape(delta.shape[0] if delta.dim() > 1 else 1, -1).double()
    scale = rows.abs().amax(dim=1, keepdim=True) / 127.0
    q = torch.where(scale > 0, torch.round(rows / torch.where(scale > 0, scale, 1.0)), 0.0)
    return {"q": q.to(torch.int8).reshape(delta.shape), "scale": scale.float().reshape(-1)}


def _dequantise(packed: Mapping[str, torch.Tensor], like: torch.Tensor) -> torch.Tensor:
    q, scale = packed["q"], packed["scale"]
    rows = q.reshape(scale.shape[0], -1).float() * scale.float()[:, None]
    return rows.reshape(like.shape).to(like.dtype)


def pack_experts(base: Mapping[str, torch.Tensor], experts: Mapping[str, Mapping[str, torch.Tensor]],
                 groups: Sequence[str]) -> dict[str, Any]:
    """The ``style_experts`` entry of a checkpoint whose flow has state `base`: per style (one of
    the mixture's `groups`), its expert's state as int8 deltas from `base`.  An expert must hold
    exactly the tensors of `base`, with their shapes; integer and boolean buffers must equal the
    base's."""
    styles = {}
    for style, state in experts.items():
        if style not in groups:
            raise GraphMoGlowError(f"style expert {style!r} is not one of the mixture's styles ({', '.join(groups)})")
        missing, extra = sorted(set(base) - set(state)), sorted(set(state) - set(base))
        if missing or extra:
            raise GraphMoGlowError(f"style expert {style!r} is another model config: it "
                                   + (f"lacks {len(missing)} tensors of the flow ({missing[0]}, ...)" if missing else
                                      f"has {len(extra)} tensors the flow lacks ({extra[0]}, ...)"))
        deltas = {}
        for key, value in base.items():
            other = state[key]
            if tuple(other.shape) != tuple(value.shape):
                raise GraphMoGlowError(f"style expert {style!r}: {key} is {tuple(other.shape)}, the flow's is "
                                       f"{tuple(value.shape)} (another model config)")
            if not value.is_floating_point():
                if not torch.equal(other.to(value.dtype), value):
                    raise GraphMoGlowError(f"style expert {style!r}: its {key} differs from the flow's")
                continue
            delta = other.float() - value.float()
            if delta.numel() and delta.abs().max() > 0:
                deltas[key] = _quantise(delta)
        styles[style] = deltas
    return {"format": FORMAT, "groups": list(groups), "styles": styles}


class StyleExperts:
    """The experts a checkpoint carries, as flows built on demand from its own flow `model`.

    Arguments:
        model: the checkpoint's flow (`models.MotionFlow`); never modified.
        entry: the checkpoint's ``style_experts`` (`pack_experts`).
        where: names the checkpoint in errors.
    """

    def __init__(self, model: Any, entry: Mapping[str, Any], where: str = "checkpoint"):
        if not isinstance(entry, Mapping) or entry.get("format") != FORMAT:
            raise GraphMoGlowError(f"{where}: style_experts is not a {FORMAT} entry")
        self.model = model
        self.groups = list(entry.get("groups", []))
        self.styles: dict[str, dict] = dict(entry.get("styles", {}))
        base = model.state_dict()
        for style, deltas in self.styles.items():
            if style not in self.groups:
                raise GraphMoGlowError(f"{where}: style expert {style!r} is not one of its styles")
            for key, packed in deltas.items():
                try:
                    fits = key in base and tuple(packed["q"].shape) == tuple(base[key].shape) and \
                        packed["q"].dtype == torch.int8 and packed["scale"].numel() == (
                            base[key].shape[0] if base[key].dim() > 1 else 1)
                    finite = bool(torch.isfinite(packed["scale"]).all())
                except (KeyError, TypeError, AttributeError, IndexError):
                    fits = finite = False
                if not fits:
                    raise GraphMoGlowError(f"{where}: style expert {style!r} does not fit the flow ({key}; "
                                           "another model config, or a damaged entry)")
                if not finite:
                    raise GraphMoGlowError(f"{where}: style expert {style!r} holds NaN/inf ({key})")
        self._flows: dict[str, Any] = {}

    def filled_by(self, styles: Sequence[str | None]) -> list[str | None]:
        """Each take's flow key: its style where that style has an expert, else None (the model)."""
        return [s if s in self.styles else None for s in styles]

    def flow(self, style: str | None) -> Any:
        """The flow that fills takes of `style` (None or a style without an expert: the model)."""
        if style not in self.styles:
            return self.model
        if style not in self._flows:
            flow = copy.deepcopy(self.model)
            state = flow.state_dict()
            with torch.no_grad():
                for key, packed in self.styles[style].items():
                    state[key].add_(_dequantise(packed, state[key]).to(state[key].device))
            flow.eval()
            self._flows[style] = flow
        return self._flows[style]


def experts_of(model: Any, info: Mapping[str, Any]) -> StyleExperts | None:
    """The style experts checkpoint `info` carries for its flow `model`, None where it carries none."""
    entry = info.get("style_experts")
    return None if entry is None else StyleExperts(model, entry, str(info.get("path", "checkpoint")))


def experts_apply(map_cfg: Any, model: Any, density: Any, styles: Sequence[str | None] | None) -> bool:
    """Whether `map` fills with the checkpoint's style experts (where it carries some): the setting
    is on (`MapConfig.style_experts`), the start is a style mixture (each take's `styles` known)
    and `map` ascends the model's own density (`density` is `model`: no reversed model or
    product of experts in its place)."""
    return bool(map_cfg.style_experts) and styles is not None and density is model


def picked_styles(filler: Any) -> list[str | None] | None:
    """Each take's style as the style mixture `filler` picked it in its last fill (None: component
    0, every clip's); None where `filler` is not a mixture or has not filled."""
    pick = getattr(filler, "last_choice", None)
    if pick is None or not hasattr(filler, "groups"):
        return None
    return [filler.groups[k - 1] if k > 0 else None for k in np.asarray(pick)]


def interior_styles(styles: Sequence[str | None], hidden: np.ndarray) -> list[str | None]:
    """`styles` with None (the model) for every take with a hidden run at its first or last frame:
    experts fill only takes whose gaps are all interior.  Chosen on validation (round 25, every 3rd
    window, seed-1 masks): inside a take the experts' `map` was 0.926-0.997 x the model's in every
    setting; at a take's edge (the paper protocol, mirror-averaged) they gained 0.5-3.9 % on the leg,
    both limbs and 4 random markers and lost 4.8 % on the right arm."""
    edge = mirrored_takes(hidden, "edges")  # the takes the mirror average calls edge takes: the same rule
    return [None if e else s for s, e in zip(styles, edge)]


def gate_styles(experts: StyleExperts, styles: Sequence[str | None], start: np.ndarray, hidden: np.ndarray,
                margin: float = 0.0) -> tuple[list[str | None], np.ndarray]:
    """`styles` with None (the model) for every take whose style's expert does not find it more
    likely than the model does: its `guard.typicality` of the take as `start` fills it (the
    observed frames; nats per pose coordinate) must exceed the model's by more than `margin`.  A
    take neither can judge (NaN) goes to the model.  Also the (N,) gains (expert - model; NaN
    for takes without an expert).  One forward pass of the model and of each expert used."""
    from .guard import typicality

    if len(styles) != len(start):
        raise GraphMoGlowError(f"{len(styles)} picked styles for {len(start)} takes")
    keys = experts.filled_by(styles)
    gain = np.full(len(keys), np.nan)
    rows = np.flatnonzero([k is not None for k in keys])
    if len(rows):
        tau_model = typicality(experts.model, start[rows], hidden[rows])
        for style in dict.fromkeys(keys[i] for i in rows):
            these = np.flatnonzero([keys[i] == style for i in rows])
            picked = rows[these]
            gain[picked] = typicality(experts.flow(style), start[picked], hidden[picked]) - tau_model[these]
    through = np.nan_to_num(gain, nan=-np.inf) > margin
    return [k if ok else None for k, ok in zip(keys, through)], gain


def fill_by_style(run: Callable[[Any, np.ndarray, Any], np.ndarray], experts: StyleExperts,
                  styles: Sequence[str | None], n: int, precision: Any = None) -> np.ndarray:
    """Fill `n` takes with ``run(flow, rows, precision_of_rows)`` (an (len(rows), T, D) fill), one
    call per flow: the takes whose style has an expert with it, the others with the model."""
    if len(styles) != n:
        raise GraphMoGlowError(f"{len(styles)} picked styles for {n} takes")
    keys = experts.filled_by(styles)
    out: np.ndarray | None = None
    for style in dict.fromkeys(keys):
        rows = np.flatnonzero([k == style for k in keys])
        part = run(experts.flow(style), rows, None if precision is None else precision.takes(rows))
        if out is None:
            out = np.empty((n, *part.shape[1:]), dtype=part.dtype)
        out[rows] = part
    assert out is not None
    return out
