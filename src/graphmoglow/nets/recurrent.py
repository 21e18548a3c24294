"""The coupling's conditioning network: [S-GCN on x_b1] -> 2-layer LSTM -> zero-init Linear.

Part of `graphmoglow.nets`, used by `graphmoglow.flows.coupling.AffineCoupling`.  MG feeds
the flattened x_b1 and the conditioning (history + controls) to the LSTM (MoGlow); SMG and
STMG first run an S-GCN over x_b1 as a graph signal (Eq. 11) and feed its flattened
features (Eq. 13).  The last layer is zero-initialised so every coupling starts as a fixed
scale (sigmoid(2)) and zero shift, Glow's trick for a stable start.  The LSTM state (h, c)
is explicit: passed in, returned.  With ``bf16`` the graph convolutions and the LSTM run
under bfloat16 autocast (CPU AMX / GPU tensor cores); the outputs return as float32 so
log-dets stay in float32.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch import nn

from .sgcn import SGCN

LSTMState = tuple[torch.Tensor, torch.Tensor]


class CouplingNet(nn.Module):
    """x_b1 (B, T, V, C1), cond (B, T, P), state -> shift, raw (B, T, V, C2), state.

    Arguments:
        nodes: V.
        in_channels: C1, channels of x_b1 per node.
        out_channels: C2, transformed channels per node.
        cond_dim: P, per-frame conditioning features.
        hidden: LSTM hidden units.
        lstm_layers: LSTM layers.
        adjacency: partition tensor for the S-GCN, or None for MG (no graph convolution).
        gcn_features: F, S-GCN channels per node.
        gcn_layers: S-GCN layers.
    """

    def __init__(self, nodes: int, in_channels: int, out_channels: int, cond_dim: int,
                 hidden: int, lstm_layers: int = 2, adjacency: Optional[np.ndarray] = None,
                 gcn_features: int = 16, gcn_layers: int = 2):
        super().__init__()
        self.nodes, self.out_channels = nodes, out_channels
        self.gcn = None if adjacency is None else SGCN(adjacency, in_channels, gcn_features, gcn_layers)
        feat = nodes * (in_channels if adjacency is None else gcn_features)
        self.lstm = nn.LSTM(feat + cond_dim, hidden, num_layers=lstm_layers, batch_first=True)
        self.out = nn.Linear(hidden, 2 * nodes * out_channels)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.bf16 = False

    def forward(self, x1: torch.Tensor, cond: torch.Tensor, state: Optional[LSTMState] = None):
        b, t = x1.shape[:2]
        with torch.autocast(x1.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            g = x1 if self.gcn is None else self.gcn(x1)
            inp = torch.cat([g.reshape(b, t, -1), cond.to(g.dtype)], dim=-1)
            if state is not None:
                state = (state[0].to(inp.dtype), state[1].to(inp.dtype))
            h, state = self.lstm(inp, state)
        dtype = self.out.weight.dtype  # float32 (or float64 in tests), whatever ran inside
        out = self.out(h.to(dtype)).reshape(b, t, self.nodes, 2, self.out_channels)
        # Carry the state in the parameters' dtype, so chaining is dtype-stable under bf16.
        return out[..., 0, :], out[..., 1, :], (state[0].to(dtype), state[1].to(dtype))
