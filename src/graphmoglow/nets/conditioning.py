"""The history conditioning: a standardised window -> the conditioning of every target frame.

Part of `graphmoglow.nets`; `graphmoglow.models.MotionFlow` owns one `HistoryEncoder` (as
``model.encoder``) and feeds its output to every coupling.  Target frame t is conditioned
on the H previous poses (frames t-H..t-1) and the controls of frames t-H..t.  In order:

1. marker dropout (training only): every history marker is hidden with probability
   `marker_dropout`, on top of `mask` (a missing-marker augmentation);
2. mask fill: hidden markers are replaced before they condition anything, by 0 cm in the
   root frame (``mask_fill="zero"``, the paper's M_b (.) X protocol) or by the training mean
   (``"mean"``, 0 after standardisation);
3. the observed/hidden indicator appended per node (``mask_channel``);
4. the H history frames unfolded per target frame (lazily, per batch);
5. MoGlow's history dropout (training only): a whole history frame set to the mean
   (standardised 0) with probability `history_dropout`, drawn per target frame and slot;
6. the history encoded: flattened (MG) or by the ST-GCN (SMG, STMG; Eq. 12) under
   bfloat16 autocast when `bf16` (returned in the input's dtype), and the H + 1 controls
   appended.

Everything that decides what the conditioning is (dropouts, fill, indicator, precision) is
fixed at construction; `bf16` is changed afterwards only by `MotionFlow.set_bf16`.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from .stgcn import STGCN

MASK_FILLS = ("zero", "mean")


class HistoryEncoder(nn.Module):
    """Standardised poses (B, T, M, 3) and controls (B, T, 3) -> conditioning (B, T-H, P).

    Arguments:
        n_joints: M.
        history: H, past frames conditioning each frame.
        blocks: the ST-GCN over the history (SMG, STMG), or None for the flattened history
            (MG).  Its in_channels must be 3, or 4 with `mask_channel`.
        mask_fill: "zero" (0 cm, root frame) or "mean" (training mean) for hidden markers.
        mask_channel: append the observed indicator per node to the history input.
        history_dropout: probability of dropping a whole history frame (training; 0 = off).
        marker_dropout: probability of hiding each history marker (training; 0 = off).
        bf16: run the ST-GCN under bfloat16 autocast.
    """

    def __init__(self, n_joints: int, history: int, blocks: Optional[STGCN] = None,
                 mask_fill: str = "zero", mask_channel: bool = False, history_dropout: float = 0.0,
                 marker_dropout: float = 0.0, bf16: bool = False):
        super().__init__()
        if mask_fill not in MASK_FILLS:
            raise ValueError(f"mask_fill must be one of {MASK_FILLS}, got {mask_fill!r}")
        self.n_joints, self.history = n_joints, history
        # The attribute name `blocks` keeps the checkpoint keys `encoder.blocks.k.*`.
        self.blocks = blocks
        self.mask_fill, self.mask_channel = mask_fill, mask_channel
        self.history_dropout, self.marker_dropout = history_dropout, marker_dropout
        self.bf16 = bf16
        node_channels = 3 + int(mask_channel)
        self.history_dim = blocks.out_dim if blocks is not None else history * n_joints * node_channels
        #: P: history features + the 3 (H + 1) controls.
        self.out_dim = self.history_dim + 3 * (history + 1)

    def forward(self, pose: torch.Tensor, control: torch.Tensor, mask: Optional[torch.Tensor],
                zero_cm: torch.Tensor) -> torch.Tensor:
        """Conditioning of target frames H..T-1.

        Arguments:
            pose: (B, T, M, 3) standardised poses of the window.
            control: (B, T, 3) standardised controls.
            mask: (B, T, M) bool, True = observed, or None (all observed).
            zero_cm: (M, 3) where 0 cm lies after standardisation (-mean / std), the value
                of a hidden marker under ``mask_fill="zero"``.

        Returns:
            (B, T - H, P), P = `out_dim`.
        """
        b, t, m, _ = pose.shape
        h = self.history
        if self.training and self.marker_dropout > 0:
            drop = torch.rand(b, t, m, device=pose.device) < self.marker_dropout
            mask = ~drop if mask is None else mask & ~drop
        if mask is not None:
            mask = mask.to(torch.bool)
            fill = zero_cm if self.mask_fill == "zero" else pose.new_zeros(m, 3)
            pose = torch.where(mask[..., None], pose, fill.expand_as(pose))
        if self.mask_channel:
            ind = pose.new_ones(b, t, m, 1) if mask is None else mask[..., None].to(pose.dtype)
            pose = torch.cat([pose, ind], dim=-1)
        # Unfold lazily: hist[:, i] = frames i..i+H-1 for target frame i+H.
        hist = pose[:, :-1].unfold(1, h, 1).movedim(-1, 2)  # (B, T-H, H, M, c)
        ctrl = control.unfold(1, h + 1, 1).movedim(-1, 2).reshape(b, t - h, -1)  # (B, T-H, 3(H+1))
        if self.training and self.history_dropout > 0:
            keep = torch.rand(b, t - h, h, 1, 1, device=pose.device) >= self.history_dropout
            if self.mask_channel:
                # Dropping a frame zeroes its poses; the indicator says what was observed.
                hist = torch.cat([hist[..., :3] * keep, hist[..., 3:]], dim=-1)
            else:
                hist = hist * keep
        if self.blocks is not None:
            c = hist.shape[-1]
            with torch.autocast(pose.device.type, dtype=torch.bfloat16, enabled=self.bf16):
                feat = self.blocks(hist.reshape(b * (t - h), h, m, c))
            feat = feat.to(pose.dtype).reshape(b, t - h, -1)
        else:
            feat = hist.reshape(b, t - h, -1)
        return torch.cat([feat, ctrl], dim=-1)
