"""ActNorm (Glow): per-(node, channel) affine normalisation with data-dependent initialisation.

Part of `graphmoglow.flows`; follows the layer contract of `flows.base` (stateless: the
state passes through, the conditioning is ignored).  The "initialised" flag is a buffer, so it is saved with the
model and a reloaded model never re-initialises (the public MoGlow code forgets this).
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from .base import FlowOutput, InvertibleLayer, LayerState


class ActNorm(InvertibleLayer):
    """y = (x + bias) * exp(log_scale), per node and channel.

    On the first forward pass in training mode (or an explicit `initialize`) bias and
    log_scale are set so that the batch's activations have zero mean and unit variance per
    (node, channel), pooled over batch and frames.

    Arguments:
        nodes: V, nodes per frame (1 in the flat layout).
        channels: C, channels per node.
        eps: added to the standard deviation at initialisation, so a channel that is
            constant in the first batch gets a large but finite scale.
    """

    def __init__(self, nodes: int, channels: int, eps: float = 1e-6):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(nodes, channels))
        self.log_scale = nn.Parameter(torch.zeros(nodes, channels))
        self.register_buffer("initialized", torch.tensor(False))
        self.eps = eps

    @torch.no_grad()
    def initialize(self, x: torch.Tensor) -> None:
        """Data-dependent initialisation from activations x (B, T, V, C)."""
        flat = x.detach().float().reshape(-1, *x.shape[-2:])
        mean = flat.mean(0)
        std = flat.std(0, unbiased=False)
        self.bias.copy_(-mean)
        self.log_scale.copy_(-torch.log(std + self.eps))
        self.initialized.fill_(True)

    def _logdet(self, x: torch.Tensor) -> torch.Tensor:
        """sum(log_scale), the same for every frame: (B, T)."""
        return self.log_scale.sum().expand(x.shape[:-2])

    def forward(self, x: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        if self.training and not bool(self.initialized):
            self.initialize(x)
        y = (x + self.bias) * torch.exp(self.log_scale)
        return y, self._logdet(x), state

    def inverse(self, y: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        x = y * torch.exp(-self.log_scale) - self.bias
        return x, -self._logdet(y), state
