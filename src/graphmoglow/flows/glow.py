"""A chain of Glow steps (ActNorm -> invertible 1x1 conv -> affine coupling) and the prior.

Part of `graphmoglow.flows`; `graphmoglow.models` wraps it with the conditioning networks
and the data standardisation.  The recurrent state of a chain is a tuple with one entry
per coupling (that coupling's LSTM (h, c)), passed in and returned explicitly.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import torch
from torch import nn

from .actnorm import ActNorm
from .coupling import AffineCoupling
from .invconv import InvConv1x1

LOG_2PI = math.log(2 * math.pi)


def gaussian_log_prob(z: torch.Tensor) -> torch.Tensor:
    """Standard normal log density of z (B, T, V, C), summed over (V, C) -> (B, T)."""
    z = z.to(torch.promote_types(z.dtype, torch.float32))
    return -0.5 * (z * z + LOG_2PI).sum(dim=(-2, -1))


class FlowStep(nn.Module):
    """One step of flow: ActNorm, 1x1 conv, affine coupling.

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

    def forward(self, x: torch.Tensor, cond: torch.Tensor, state: Any = None):
        x, ld1 = self.actnorm(x)
        x, ld2 = self.invconv(x)
        x, ld3, state = self.coupling(x, cond, state)
        return x, ld1 + ld2 + ld3, state

    def inverse(self, z: torch.Tensor, cond: torch.Tensor, state: Any = None):
        z, ld3, state = self.coupling.inverse(z, cond, state)
        z, ld2 = self.invconv.inverse(z)
        z, ld1 = self.actnorm.inverse(z)
        return z, ld1 + ld2 + ld3, state


class Glow(nn.Module):
    """K flow steps; forward = data -> latent, log-dets summed per frame.

    Arguments:
        steps: the `FlowStep`s, applied in order in the forward direction.
    """

    def __init__(self, steps: Sequence[FlowStep]):
        super().__init__()
        self.steps = nn.ModuleList(steps)

    def forward(self, x: torch.Tensor, cond: Any, state: Sequence[Any] | None = None):
        """cond: one tensor for all steps, or a sequence with one per step."""
        state = state if state is not None else (None,) * len(self.steps)
        logdet = x.new_zeros(x.shape[:-2])
        new_state = []
        for k, step in enumerate(self.steps):
            x, ld, s = step(x, cond[k] if isinstance(cond, (list, tuple)) else cond, state[k])
            logdet = logdet + ld
            new_state.append(s)
        return x, logdet, tuple(new_state)

    def inverse(self, z: torch.Tensor, cond: Any, state: Sequence[Any] | None = None):
        state = state if state is not None else (None,) * len(self.steps)
        logdet = z.new_zeros(z.shape[:-2])
        new_state: list[Any] = [None] * len(self.steps)
        for k in reversed(range(len(self.steps))):
            c = cond[k] if isinstance(cond, (list, tuple)) else cond
            z, ld, new_state[k] = self.steps[k].inverse(z, c, state[k])
            logdet = logdet + ld
        return z, logdet, tuple(new_state)
