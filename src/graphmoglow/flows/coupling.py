"""Conditional affine coupling (Glow / MoGlow) with an explicit recurrent state.

Part of `graphmoglow.flows`; follows the layer contract of `flows.base`.  Channels of every
node split into a conditioning part x_b1 (the first `split` channels) and a transformed
part x_b2: y_b2 = (x_b2 + shift) * scale, scale = sigmoid(raw + 2) + eps (MoGlow's choice:
the scale starts near 0.88 and can never reach 0, which keeps the inverse stable),
logdet = sum log scale.  shift and raw come from a conditioning network (see
`graphmoglow.nets.recurrent.CouplingNet`) fed with x_b1, the per-frame conditioning and the
network's recurrent state, which is this layer's state.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from .base import FlowOutput, InvertibleLayer, LayerState


class AffineCoupling(InvertibleLayer):
    """Affine coupling over (B, T, V, C) tensors; the net sees x_b1 and the conditioning.

    Arguments:
        split: number of channels per node in x_b1 (flat layout: 3M // 2; graph layout: 1).
        net: module ``net(x_b1 (B,T,V,split), cond (B,T,P), state) -> (shift, raw, state)``
            with shift/raw of shape (B, T, V, C - split).
        eps: floor added to the sigmoid scale.

    The log-det is computed in at least float32, whatever precision the net ran in.
    """

    def __init__(self, split: int, net: nn.Module, eps: float = 1e-6):
        super().__init__()
        self.split = split
        self.net = net
        self.eps = eps

    def _scale_shift(self, x1: torch.Tensor, cond: Optional[torch.Tensor],
                     state: LayerState) -> tuple[torch.Tensor, torch.Tensor, LayerState]:
        if cond is None:
            raise ValueError("AffineCoupling needs the conditioning (B, T, P)")
        shift, raw, state = self.net(x1, cond, state)
        dtype = torch.promote_types(x1.dtype, torch.float32)  # never below float32
        scale = torch.sigmoid(raw.to(dtype) + 2.0) + self.eps
        return shift.to(dtype), scale, state

    def forward(self, x: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        x1, x2 = x[..., : self.split], x[..., self.split :]
        shift, scale, state = self._scale_shift(x1, cond, state)
        y2 = (x2 + shift) * scale
        logdet = torch.log(scale).sum(dim=(-2, -1))
        return torch.cat([x1, y2], dim=-1), logdet, state

    def inverse(self, y: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        y1, y2 = y[..., : self.split], y[..., self.split :]
        shift, scale, state = self._scale_shift(y1, cond, state)
        x2 = y2 / scale - shift
        logdet = torch.log(scale).sum(dim=(-2, -1))
        return torch.cat([y1, x2], dim=-1), -logdet, state
