"""A chain of Glow steps (ActNorm -> invertible 1x1 conv -> affine coupling) and the prior.

Part of `graphmoglow.flows`; `graphmoglow.models` wraps it with the conditioning networks
and the data standardisation.  Steps and chain follow the layer contract of `flows.base`
and run through its one `cascade` in both directions.  The recurrent state of a chain is a
tuple with one entry per step (that step's coupling's LSTM (h, c)), passed in and returned.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from torch import nn

from .actnorm import ActNorm
from .base import CompositeLayer, FlowOutput, LayerState, cascade
from .coupling import AffineCoupling
from .invconv import InvConv1x1

LOG_2PI = math.log(2 * math.pi)


def gaussian_log_prob(z: torch.Tensor) -> torch.Tensor:
    """Standard normal log density of z (B, T, V, C), summed over (V, C) -> (B, T)."""
    z = z.to(torch.promote_types(z.dtype, torch.float32))
    return -0.5 * (z * z + LOG_2PI).sum(dim=(-2, -1))


class FlowStep(CompositeLayer):
    """One step of flow: ActNorm, 1x1 conv, affine coupling; its state is the coupling's.

    Arguments:
        nodes: V.
        channels: C.
        coupling: the step's `AffineCoupling`.
    """

    def __init__(self, nodes: int, channels: int, coupling: AffineCoupling):
        super().__init__()
        self.actnorm = ActNorm(nodes, channels)
        self.invconv = InvConv1x1(nodes, channels)
        self.coupling = coupling

    def _run(self, x: torch.Tensor, cond: Optional[torch.Tensor], state: LayerState,
             inverse: bool) -> FlowOutput:
        layers = (self.actnorm, self.invconv, self.coupling)
        x, logdet, states = cascade(layers, x, cond, (None, None, state), inverse)
        return x, logdet, states[2]


class Glow(CompositeLayer):
    """K flow steps; forward = data -> latent, log-dets summed per frame.

    The state is a tuple with one entry per step (None = every step starts from zero).

    Arguments:
        steps: the `FlowStep`s, applied in order in the forward direction.
    """

    def __init__(self, steps: Sequence[FlowStep]):
        super().__init__()
        self.steps = nn.ModuleList(steps)

    def _run(self, x: torch.Tensor, cond: Optional[torch.Tensor], state: LayerState,
             inverse: bool) -> FlowOutput:
        if state is None:
            state = (None,) * len(self.steps)
        if not isinstance(state, (tuple, list)) or len(state) != len(self.steps):
            raise ValueError(f"a Glow of {len(self.steps)} steps needs one state per step")
        return cascade(list(self.steps), x, cond, tuple(state), inverse)
