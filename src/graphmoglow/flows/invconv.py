"""Invertible 1x1 convolution (Glow) with an LU parametrisation, shared by all nodes.

Part of `graphmoglow.flows`; follows the layer contract of `flows.base` (stateless, the
conditioning ignored).  W = P L (U + diag(sign * exp(log_s))) with P a fixed
permutation, L unit lower-triangular, U strictly upper-triangular; log|det W| = sum(log_s),
so the log-det costs nothing and W stays invertible.  In the flat layout W is 3M x 3M; in
the graph layout it is C x C (3 x 3) and acts on every node alike, exactly Glow's 1x1 conv
with nodes as pixels, so the log-det is V * log|det W|.

Sampling calls the inverse once per frame; W and W^-1 are cached and the cache is keyed on
the parameters' in-place version counters (bumped by optimiser steps and load_state_dict),
device and dtype, so it refreshes whenever the weights change.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from .base import FlowOutput, InvertibleLayer, LayerState


class InvConv1x1(InvertibleLayer):
    """y = x W^T over the channel axis of (B, T, V, C) tensors.

    Arguments:
        nodes: V, nodes sharing the matrix (the log-det counts each node).
        channels: C, size of the square matrix.
    """

    def __init__(self, nodes: int, channels: int):
        super().__init__()
        self.nodes = nodes
        # Random rotation init (Glow): orthogonal, so the layer starts volume preserving.
        q, _ = torch.linalg.qr(torch.randn(channels, channels, dtype=torch.float64))
        p, l, u = torch.linalg.lu(q)
        s = torch.diagonal(u)
        self.register_buffer("perm", p.float())
        self.register_buffer("sign_s", torch.sign(s).float())
        self.register_buffer("l_mask", torch.tril(torch.ones(channels, channels), -1))
        self.lower = nn.Parameter(l.float() * self.l_mask)
        self.upper = nn.Parameter(torch.triu(u, 1).float())
        self.log_s = nn.Parameter(torch.log(torch.abs(s)).float())
        self._cache: tuple[tuple, torch.Tensor, torch.Tensor] | None = None

    def weight(self) -> torch.Tensor:
        """The C x C matrix W (recomputed; differentiable)."""
        eye = torch.eye(self.lower.shape[0], device=self.lower.device, dtype=self.lower.dtype)
        lower = self.lower * self.l_mask + eye
        upper = self.upper * self.l_mask.T + torch.diag(self.sign_s * torch.exp(self.log_s))
        return self.perm @ lower @ upper

    def _cached(self) -> tuple[torch.Tensor, torch.Tensor]:
        key = (self.lower._version, self.upper._version, self.log_s._version,
               self.lower.device, self.lower.dtype, id(self.lower), id(self.upper), id(self.log_s))
        if self._cache is None or self._cache[0] != key:
            with torch.no_grad():
                w = self.weight()
                self._cache = (key, w, torch.linalg.inv(w))
        return self._cache[1], self._cache[2]

    def _logdet(self, x: torch.Tensor) -> torch.Tensor:
        """V * log|det W|, the same for every frame: (B, T)."""
        return (self.nodes * self.log_s.sum()).expand(x.shape[:-2])

    def forward(self, x: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        # Training needs gradients through W; evaluation without grad can use the cache.
        w = self.weight() if torch.is_grad_enabled() else self._cached()[0]
        return x @ w.T, self._logdet(x), state

    def inverse(self, y: torch.Tensor, cond: Optional[torch.Tensor] = None,
                state: LayerState = None) -> FlowOutput:
        if torch.is_grad_enabled():
            w_inv = torch.linalg.inv(self.weight())
        else:
            w_inv = self._cached()[1]
        return y @ w_inv.T, -self._logdet(y), state
