"""Spatial graph convolution (Eq. 9): y_i = sum_k sum_j A_k[i, j] x_j W_k + b.

Part of `graphmoglow.nets`; A is the partition tensor of `graph.partition_adjacency`, one
weight matrix W_k per subset (this is what makes the convolution see "closer", "farther"
and "self" differently, as a pixel's position in an image kernel does).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class SpatialGraphConv(nn.Module):
    """One S-GCN layer on (..., V, C_in) -> (..., V, C_out).

    Arguments:
        adjacency: (K, V, V) partition tensor (row-normalised subsets).
        in_channels: C_in.
        out_channels: C_out.
    """

    def __init__(self, adjacency: np.ndarray, in_channels: int, out_channels: int):
        super().__init__()
        a = torch.as_tensor(np.asarray(adjacency), dtype=torch.float32)
        self.register_buffer("adjacency", a)
        self.n_subsets = a.shape[0]
        self.out_channels = out_channels
        self.linear = nn.Linear(in_channels, self.n_subsets * out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k, v, _ = self.adjacency.shape
        # Apply W_k first (one matmul for all subsets), then aggregate over neighbours.
        xw = self.linear(x).reshape(*x.shape[:-1], k, self.out_channels)  # (..., V, K, C)
        xw = xw.movedim(-2, -3)  # (..., K, V, C)
        y = torch.matmul(self.adjacency.to(xw.dtype), xw)  # (..., K, V, C)
        return y.sum(dim=-3)


class SGCN(nn.Module):
    """A stack of S-GCN layers with ReLU between them (and after the last: features, not
    outputs, feed the LSTM).

    Arguments:
        adjacency: (K, V, V) partition tensor.
        in_channels: per-node input channels.
        features: F, channels of every layer.
        layers: number of layers.
    """

    def __init__(self, adjacency: np.ndarray, in_channels: int, features: int, layers: int = 2):
        super().__init__()
        dims = [in_channels] + [features] * layers
        self.layers = nn.ModuleList(
            SpatialGraphConv(adjacency, a, b) for a, b in zip(dims[:-1], dims[1:])
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = torch.relu(layer(x))
        return x
