"""The one contract of every invertible layer, and the cascade that chains layers.

Part of `graphmoglow.flows`.  Every layer (ActNorm, 1x1 conv, coupling, a flow step, the
whole chain) is called the same way in both directions::

    y, logdet, state = layer(x, cond, state)          # data -> latent
    x, logdet, state = layer.inverse(y, cond, state)  # latent -> data

``logdet`` is log |det dy/dx| per frame, shape (B, T), in the forward direction and its
negative (log |det dx/dy|) in the inverse direction.  ``cond`` is the per-frame
conditioning (B, T, P) or None for layers that ignore it; ``state`` is the layer's explicit
recurrent state (a pytree of tensors; None for stateless layers and for "start from zero"),
passed in and returned, never kept on the layer.  So a composite never asks what a layer
is: `cascade` chains any of them and sums the log-dets (nflows' `CompositeTransform`).
"""

from __future__ import annotations

from typing import Optional, Sequence, Union

import torch
from torch import nn

#: Recurrent state of a layer: None (stateless / zero start), a tensor, or a tuple of states
#: (an LSTM's (h, c); a chain's one entry per step).
LayerState = Union[None, torch.Tensor, tuple["LayerState", ...]]

#: What `forward` and `inverse` return: (output, logdet (B, T), state).
FlowOutput = tuple[torch.Tensor, torch.Tensor, LayerState]


class InvertibleLayer(nn.Module):
    """Base of every invertible layer: ``forward`` = data -> latent, ``inverse`` = back.

    Tensors are (B, T, V, C): batch, frames, nodes, channels.  Subclasses implement both
    directions with the signature below and return a `FlowOutput`.
    """

    def forward(self, x: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        raise NotImplementedError

    def inverse(self, y: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        raise NotImplementedError


class CompositeLayer(InvertibleLayer):
    """An invertible layer made of others: subclasses give `_run(x, cond, state, inverse)`
    (usually one `cascade`), which serves both directions."""

    def _run(self, x: torch.Tensor, cond: Optional[torch.Tensor], state: LayerState,
             inverse: bool) -> FlowOutput:
        raise NotImplementedError

    def forward(self, x: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        return self._run(x, cond, state, inverse=False)

    def inverse(self, y: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        return self._run(y, cond, state, inverse=True)


def cascade(layers: Sequence[InvertibleLayer], x: torch.Tensor, cond: Optional[torch.Tensor],
            states: Sequence[LayerState], inverse: bool = False) -> tuple[torch.Tensor, torch.Tensor, tuple[LayerState, ...]]:
    """Run `layers` in order (forward) or in reverse order through their inverses.

    Arguments:
        layers: the layers, in the forward (data -> latent) order.
        x: input (B, T, V, C): data for ``inverse=False``, latent for ``inverse=True``.
        cond: conditioning handed to every layer alike.
        states: one state per layer, in the order of `layers`.
        inverse: direction.

    Returns:
        the output, the summed log-det (B, T) in that direction, and the new states in the
        order of `layers` (whatever the direction).
    """
    logdet = x.new_zeros(x.shape[:-2])
    new_states: list[LayerState] = list(states)
    order = reversed(range(len(layers))) if inverse else range(len(layers))
    for k in order:
        layer = layers[k]
        x, ld, new_states[k] = layer.inverse(x, cond, states[k]) if inverse else layer(x, cond, states[k])
        logdet = logdet + ld
    return x, logdet, tuple(new_states)
