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

    def dense(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The layer as one linear map on the flattened nodes: (V C_out, V C_in) and (V C_out,).

        M[i c, j d] = sum_k A_k[i, j] W_k[c, d] and bias[i c] = sum_k (sum_j A_k[i, j]) b_k[c]:
        the same function as Eq. 9, as a single matrix product.  Built from the parameters on
        every call (K V^2 C_in C_out multiply-adds, negligible), so gradients reach W and b."""
        k, v, _ = self.adjacency.shape
        c_out, c_in = self.out_channels, self.linear.in_features
        a = self.adjacency.to(self.linear.weight.dtype)
        w = self.linear.weight.reshape(k, c_out, c_in)
        m = torch.einsum("kij,kcd->icjd", a, w).reshape(v * c_out, v * c_in)
        bias = torch.einsum("kij,kc->ic", a, self.linear.bias.reshape(k, c_out)).reshape(v * c_out)
        return m, bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # One matrix product on the flattened graph signal (`dense`): on the small graphs
        # here this is faster than W_k then the neighbour sums, a batched product of tiny
        # (V, V) matrices with a transposed copy around it.
        v = self.adjacency.shape[-1]
        m, bias = self.dense()
        y = nn.functional.linear(x.reshape(*x.shape[:-2], v * x.shape[-1]), m, bias)
        return y.reshape(*x.shape[:-2], v, self.out_channels)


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
