"""The two-sided context of a gap: a non-causal dilated temporal convolution over the observed take.

Part of `graphmoglow.nets`, used by `graphmoglow.gapflow.GapFlow`.  Input per frame: the
standardised pose with every hidden joint set to 0, one observed/hidden flag per joint, the
standardised control, and a flag "this frame is inside the take" (so padding beyond either end
is told apart from a hidden frame).  Residual blocks of (GELU, dilated conv k=3, GELU, 1x1 conv)
with dilations that double, so frame t sees the observed frames on *both* sides of a gap, up to
`receptive_field` frames away -- the future the autoregressive models never see.  Output: a
context vector per frame.  With ``bf16`` the convolutions run under bfloat16 autocast and the
output returns in float32.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


class _Block(nn.Module):
    def __init__(self, width: int, dilation: int):
        super().__init__()
        self.conv = nn.Conv1d(width, width, kernel_size=3, dilation=dilation, padding=dilation)
        self.mix = nn.Conv1d(width, width, kernel_size=1)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.mix(nn.functional.gelu(self.conv(nn.functional.gelu(h))))


class TwoSidedContext(nn.Module):
    """(B, T, F) per-frame inputs -> (B, T, width) context; frame t sees t - R .. t + R.

    Arguments:
        in_features: F.
        width: channels of every block (and of the output).
        dilations: one residual block per entry; the receptive field is 1 + 2 * sum(dilations).
        bf16: run the convolutions under bfloat16 autocast.
    """

    def __init__(self, in_features: int, width: int, dilations: Sequence[int], bf16: bool = False):
        super().__init__()
        self.inp = nn.Conv1d(in_features, width, kernel_size=1)
        self.blocks = nn.ModuleList(_Block(width, d) for d in dilations)
        self.out = nn.Conv1d(width, width, kernel_size=1)
        self.reach = int(sum(dilations))
        self.bf16 = bf16

    @property
    def receptive_field(self) -> int:
        """Frames seen on each side of t."""
        return self.reach

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dtype = x.dtype
        with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            h = self.inp(x.transpose(1, 2))
            for block in self.blocks:
                h = block(h)
            h = self.out(nn.functional.gelu(h))
        return h.transpose(1, 2).to(dtype)
