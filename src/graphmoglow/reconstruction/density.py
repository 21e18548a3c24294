"""The density `map` ascends: per time direction, a weighted sum of flows' log-likelihoods.

Where it sits: `map_objective.build_objective` scores a take forward and time-reversed; by
default one flow (`models.MotionFlow`, trained on both directions) scores both.  A `MapDensity`
names, per direction, the flows that score it and their weights -- a model of the reversed
motion alone for the reversed term, or a product of experts (MG and STMG, each term weighted):

    log p(take) = sum_k w_k log p_k(take)  +  sum_j v_j log q_j(reversed take)

Every flow of one density shares the skeleton, the history H and the device; the first forward
flow answers for the density where one model is asked for (device, dtype, skeleton).  The
weights of a direction need not sum to 1, but the settings `map` was validated with assume they
do (the anchor and the bone prior are weighed against one likelihood per direction).
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import nn

from ..errors import GraphMoGlowError


class MapDensity(nn.Module):
    """Flows and weights per direction; `forward_terms` / `reverse_terms` are (flow, weight) lists
    (`reverse_terms` None: the forward ones)."""

    def __init__(self, forward_terms: Sequence[tuple[Any, float]],
                 reverse_terms: Sequence[tuple[Any, float]] | None = None):
        super().__init__()
        reverse_terms = forward_terms if reverse_terms is None else reverse_terms
        if not forward_terms or not reverse_terms:
            raise GraphMoGlowError("a map density needs at least one flow per direction")
        flows: list[Any] = []
        for f, _ in (*forward_terms, *reverse_terms):
            if not any(f is g for g in flows):
                flows.append(f)
        first = flows[0]
        for f in flows[1:]:
            if f.history != first.history or f.skeleton.names != first.skeleton.names or f.dim != first.dim:
                raise GraphMoGlowError("the flows of one map density must share skeleton, history and dimension")
        self.flows = nn.ModuleList(flows)
        self.train(first.training)  # the density's mode is its flows' (map restores it afterwards)
        self._forward = [(self._index(f), float(w)) for f, w in forward_terms]
        self._reverse = [(self._index(f), float(w)) for f, w in reverse_terms]

    def _index(self, flow: Any) -> int:
        return next(i for i, g in enumerate(self.flows) if g is flow)

    def terms(self, direction: str) -> list[tuple[Any, float]]:
        """(flow, weight) of "forward" or "reverse"."""
        chosen = self._forward if direction == "forward" else self._reverse
        return [(self.flows[i], w) for i, w in chosen]

    # what `map` asks of one flow, answered by the first
    @property
    def history(self) -> int:
        return self.flows[0].history

    @property
    def skeleton(self) -> Any:
        return self.flows[0].skeleton

    @property
    def mean(self) -> torch.Tensor:
        return self.flows[0].mean

    @property
    def bf16(self) -> bool:
        return self.flows[0].bf16

    def set_bf16(self, enabled: bool) -> None:
        for f in self.flows:
            f.set_bf16(enabled)


def as_density(model: Any) -> MapDensity:
    """`model` itself if it is a `MapDensity`, else the density of that one flow in both directions."""
    return model if isinstance(model, MapDensity) else MapDensity([(model, 1.0)])


def density_for(model: Any, cfg: Any, map_location: Any = "cpu") -> Any:
    """The density `map` ascends under `cfg` (`MapConfig`): `model` itself, or a `MapDensity`
    with the flows of ``cfg.reverse_model`` / ``cfg.expert`` loaded (eval mode, frozen, on the
    model's device and precision).  A checkpoint that is not a flow of the model's skeleton and
    history is a one-line error naming it."""
    if not cfg.reverse_model and not cfg.expert:
        return model
    from ..gapflow_io import load_model

    def load(name: str) -> Any:
        flow, info = load_model(name, map_location=map_location)
        if info.get("kind") == "gapflow":
            raise GraphMoGlowError(f"{name}: a GapFlow cannot join map's density; name a motion flow")
        flow.eval()
        flow.set_bf16(model.bf16)
        return flow

    reverse = [(load(cfg.reverse_model), 1.0)] if cfg.reverse_model else None
    forward = [(model, 1.0)]
    if cfg.expert:
        expert = load(cfg.expert)
        forward = [(model, 1.0 - cfg.expert_weight), (expert, cfg.expert_weight)]
        if reverse is None:
            reverse = forward
    try:
        return MapDensity(forward, reverse)
    except GraphMoGlowError as e:
        raise GraphMoGlowError(f"{cfg.reverse_model or cfg.expert}: {e}") from None
