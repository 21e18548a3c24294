"""ST-GCN history network (Eq. 12): S-GCN, then a temporal convolution, residual, per block.

Part of `graphmoglow.nets`; `nets.conditioning.HistoryEncoder` runs it on the history poses
and STMG's couplings share its features ("ST-GCN is applied to the past history of frames
with the same features used in each such step").  Input: the H history poses of each target
frame as a graph signal (N, H, V, C_in); output: the features of the most recent history
frame and their mean over the H frames, flattened over nodes, (N, 2 V F).  The most recent
frame carries the dynamics, the mean the slower context.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .sgcn import SpatialGraphConv


class STGCNBlock(nn.Module):
    """S-GCN -> ReLU -> temporal conv (kernel `kernel`, same padding) -> + residual -> ReLU.

    Arguments:
        adjacency: (K, V, V) partition tensor.
        in_channels: C_in.
        out_channels: C_out.
        kernel: temporal kernel size (odd; padding kernel // 2 keeps the H frames).
    """

    def __init__(self, adjacency: np.ndarray, in_channels: int, out_channels: int, kernel: int = 9):
        super().__init__()
        if kernel % 2 != 1:
            raise ValueError(f"temporal kernel must be odd, got {kernel}")
        self.gcn = SpatialGraphConv(adjacency, in_channels, out_channels)
        self.tcn = nn.Conv2d(out_channels, out_channels, (kernel, 1), padding=(kernel // 2, 0))
        self.residual = (
            nn.Identity() if in_channels == out_channels else nn.Linear(in_channels, out_channels)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (N, H, V, C_in) -> (N, H, V, C_out)."""
        y = torch.relu(self.gcn(x))
        y = self.tcn(y.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)  # conv over H per node
        return torch.relu(y + self.residual(x))


class STGCN(nn.Sequential):
    """ST-GCN blocks over the history poses; features of the last frame and the time mean.

    A `Sequential` of the `STGCNBlock`s (its parameters are named ``0.*``, ``1.*``, ...,
    which keeps the checkpoint keys ``encoder.blocks.k.*`` of `HistoryEncoder`).

    Arguments:
        adjacency: (K, V, V) partition tensor.
        in_channels: per-node input channels (3, plus 1 with the mask indicator).
        features: F.
        layers: number of ST-GCN blocks.
        kernel: temporal kernel size.
    """

    def __init__(self, adjacency: np.ndarray, in_channels: int, features: int,
                 layers: int = 2, kernel: int = 9):
        dims = [in_channels] + [features] * layers
        super().__init__(*(STGCNBlock(adjacency, a, b, kernel) for a, b in zip(dims[:-1], dims[1:])))
        self.out_dim = 2 * adjacency.shape[-1] * features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (N, H, V, C_in) -> (N, 2 V F)."""
        x = super().forward(x)
        return torch.cat([x[:, -1].flatten(1), x.mean(dim=1).flatten(1)], dim=-1)
