"""MG (MoGlow), SMG and STMG: conditional normalizing flows over poses, and their API.

Where it sits: built from `flows` (invertible layers) and `nets` (conditioning networks);
used by `train`, `sampling`, `reconstruct` and `evaluate` through the API in
docs/CONTRACTS.md (`build_model`, `log_prob`, `log_prob_step`, `sample_step`,
`initial_state`, `history`).

Data and likelihood.  Inputs and outputs are raw features in cm, MoGlow's layout (see
`graphmoglow.features`).  The model standardises internally with the buffers `mean`/`std`
(from the prepared meta.json), because the flow trains best on unit-scale inputs while
every caller should see cm.  Log-likelihoods are in the data (cm) space: the
standardisation x -> (x - mean) / std adds -sum(log std) over the 3M pose channels per frame.
`nll_stats` turns per-frame log p into NLL in nats per dimension and bits per frame.

Layouts.  ``flat`` (MoGlow, default for MG): one node with the 3M pose values as channels;
the coupling splits channels [0, 3M//2) / [3M//2, 3M).  ``graph`` (SMG, STMG; optional for
MG as an ablation): M nodes x 3 channels, every layer keeps node identity (ActNorm per node
and channel, one 3x3 1x1-conv shared by the nodes, coupling split per node: channel 0 of
every node is X_b1, channels 1-2 are transformed).  This is the only reading in which
Eq. 11's S-GCN on X_b1 convolves a signal that lives on the skeleton graph.

Conditioning of target frame t: the H previous poses (frames t-H..t-1) and the controls of
frames t-H..t.  MG feeds the flattened standardised history to each coupling's LSTM; STMG
replaces it with the features of one ST-GCN history encoder shared by all steps (Eq. 12),
and SMG uses the same encoder with its temporal convolution off (kernel 1, Sec. IV-B).  The history is unfolded inside `log_prob` from the (B, T, D) window, per batch,
never for the whole data set.

Missing markers.  `history_mask` (B, T, M), True = observed.  Hidden markers are filled
before they condition anything: ``mask_fill="zero"`` puts them at 0 cm in the root frame
(the paper's M_b (.) X protocol), ``"mean"`` at the training mean (0 after
standardisation).  ``mask_channel`` appends the observed/hidden indicator per node.
Training-only regularisers: MoGlow's history dropout (a whole past frame set to the mean,
i.e. standardised 0, with probability `history_dropout`, drawn per target frame and history
slot) and an optional per-marker dropout (`marker_dropout`, a missing-marker augmentation).

Recurrent state.  ``State`` is a tuple with one (h, c) pair per coupling; `log_prob` starts
every window from the zero state at frame H, exactly what `initial_state` returns, so
chaining `log_prob_step` reproduces `log_prob`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Optional

import numpy as np
import torch
from torch import nn

from .errors import GraphMoGlowError
from .flows import AffineCoupling, FlowStep, Glow, gaussian_log_prob
from .nets.graph import kernel_scales, partition_adjacency
from .nets.recurrent import CouplingNet
from .nets.stgcn import HistoryEncoder
from .skeleton import Skeleton

State = tuple[tuple[torch.Tensor, torch.Tensor], ...]

MODELS = ("mg", "smg", "stmg")


@dataclass
class ModelConfig:
    """Architecture of one flow (saved in every checkpoint).

    Arguments:
        model: "mg", "smg" or "stmg".
        layout: "flat" or "graph"; None = flat for mg, graph for smg/stmg.
        flow_steps: K, steps of flow (ActNorm -> 1x1 conv -> coupling).
        hidden: LSTM hidden units per layer.
        lstm_layers: LSTM layers per coupling.
        history: H, past frames conditioning each frame.
        gcn_features: F, S-GCN channels per node (SMG, STMG).
        gcn_layers: S-GCN layers per coupling.
        kernel_scales: D per step; None = the paper's schedule (`nets.graph.kernel_scales`).
        history_net: how the H history poses condition the couplings: "stgcn" (the ST-GCN
            history block of Eq. 12, shared by all steps) or "flat" (the flattened poses,
            MoGlow's input).  None = flat for mg, stgcn for smg and stmg: the paper's SMG is
            STMG "with the temporal convolution turned off" (Sec. IV-B), i.e. the same block
            with temporal kernel 1; ``model="smg", history_net="flat"`` is the raw-history
            variant (an ablation).
        stgcn_features: ST-GCN channels per node (SMG, STMG).
        stgcn_layers: ST-GCN blocks in the history encoder (SMG, STMG).
        stgcn_scale: kernel scale D of the history encoder's S-GCN.
        temporal_kernel: ST-GCN temporal kernel (frames) of STMG; SMG's is 1.
        history_dropout: probability that a whole history frame is dropped (training).
        marker_dropout: probability that a history marker is hidden (training; 0 = off).
        mask_fill: "zero" (0 cm, root frame) or "mean" (training mean) for hidden markers.
        mask_channel: append the observed indicator per node to the history input.
        scale_eps: floor of the coupling's sigmoid scale.
        min_std: floor (cm) on the standardisation's std, so a constant channel (e.g. the
            hips' horizontal position in the root frame) cannot divide by zero.
    """

    model: str = "mg"
    layout: Optional[str] = None
    flow_steps: int = 16
    hidden: int = 512
    lstm_layers: int = 2
    history: int = 10
    gcn_features: int = 16
    gcn_layers: int = 2
    kernel_scales: Optional[list[int]] = None
    history_net: Optional[str] = None
    stgcn_features: int = 16
    stgcn_layers: int = 2
    stgcn_scale: int = 1
    temporal_kernel: int = 9
    history_dropout: float = 0.95
    marker_dropout: float = 0.0
    mask_fill: str = "zero"
    mask_channel: bool = False
    scale_eps: float = 1e-6
    min_std: float = 1e-2

    def resolved_layout(self) -> str:
        return self.layout or ("flat" if self.model == "mg" else "graph")

    def resolved_history_net(self) -> str:
        return self.history_net or ("flat" if self.model == "mg" else "stgcn")

    def resolved_temporal_kernel(self) -> int:
        """STMG's temporal kernel; 1 (the temporal convolution off) for SMG."""
        return 1 if self.model == "smg" else self.temporal_kernel

    def validate(self) -> None:
        if self.model not in MODELS:
            raise GraphMoGlowError(f"unknown model {self.model!r}; choose one of {', '.join(MODELS)}")
        if self.resolved_layout() not in ("flat", "graph"):
            raise GraphMoGlowError(f"layout must be 'flat' or 'graph', got {self.layout!r}")
        if self.model != "mg" and self.resolved_layout() != "graph":
            raise GraphMoGlowError(f"{self.model} convolves over the skeleton graph and needs layout='graph'")
        if self.resolved_history_net() not in ("flat", "stgcn"):
            raise GraphMoGlowError(f"history_net must be 'flat' or 'stgcn', got {self.history_net!r}")
        if self.model == "stmg" and self.resolved_history_net() != "stgcn":
            raise GraphMoGlowError("stmg's history block is the ST-GCN (history_net='stgcn')")
        if self.mask_fill not in ("zero", "mean"):
            raise GraphMoGlowError(f"mask_fill must be 'zero' or 'mean', got {self.mask_fill!r}")
        if self.flow_steps < 1 or self.history < 1 or self.hidden < 1:
            raise GraphMoGlowError("flow_steps, history and hidden must be >= 1")
        if self.kernel_scales is not None and len(self.kernel_scales) != self.flow_steps:
            raise GraphMoGlowError(f"kernel_scales has {len(self.kernel_scales)} entries for {self.flow_steps} flow steps")
        for name in ("history_dropout", "marker_dropout"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise GraphMoGlowError(f"{name} must be in [0, 1)")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f.name for f in fields(cls)}
        if "steps" in d and "flow_steps" not in d:  # checkpoints before the rename
            d = {("flow_steps" if k == "steps" else k): v for k, v in d.items()}
        unknown = set(d) - known
        if unknown:
            raise GraphMoGlowError(f"unknown model config keys: {', '.join(sorted(unknown))}")
        return cls(**d)


def nll_stats(logp: torch.Tensor, pose_dim: int) -> dict[str, float]:
    """Per-frame log p (nats, cm space) -> NLL in nats/dim, nats/frame and bits/frame."""
    per_frame = -float(logp.detach().double().mean())
    return {"nll_nats_per_dim": per_frame / pose_dim, "nll_nats_per_frame": per_frame,
            "nll_bits_per_frame": per_frame / math.log(2)}


class MotionFlow(nn.Module):
    """Conditional flow p(pose_t | poses t-H..t-1, controls t-H..t) over raw cm features.

    Arguments:
        config: the `ModelConfig`.
        skeleton: the skeleton (graph, joint count).
        mean: per-channel mean (D,) of the training features, cm.
        std: per-channel std (D,), cm.
    """

    def __init__(self, config: ModelConfig, skeleton: Skeleton, mean: np.ndarray, std: np.ndarray):
        super().__init__()
        config.validate()
        self.config = config
        self.skeleton = skeleton
        m = skeleton.n_joints
        self.n_joints, self.pose_dim, self.dim = m, 3 * m, 3 * m + 3
        mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        std = np.asarray(std, dtype=np.float64).reshape(-1)
        if mean.shape != (self.dim,) or std.shape != (self.dim,):
            raise GraphMoGlowError(
                f"mean/std have {mean.size}/{std.size} channels; skeleton {skeleton.name} needs {self.dim}"
            )
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.tensor(np.maximum(std, config.min_std), dtype=torch.float32))
        self.layout = config.resolved_layout()
        h = config.history
        nodes, channels = (1, self.pose_dim) if self.layout == "flat" else (m, 3)
        split = channels // 2 if self.layout == "flat" else 1
        self.nodes, self.channels = nodes, channels
        hist_in = 3 + int(config.mask_channel)
        if config.resolved_history_net() == "stgcn":
            self.encoder: Optional[HistoryEncoder] = HistoryEncoder(
                partition_adjacency(skeleton, config.stgcn_scale), hist_in,
                config.stgcn_features, config.stgcn_layers, config.resolved_temporal_kernel())
            hist_dim = self.encoder.out_dim
        else:
            self.encoder = None
            hist_dim = h * m * hist_in
        cond_dim = hist_dim + 3 * (h + 1)
        scales = config.kernel_scales or kernel_scales(config.flow_steps)
        steps = []
        for k in range(config.flow_steps):
            adj = None if config.model == "mg" else partition_adjacency(skeleton, scales[k])
            net = CouplingNet(nodes, split, channels - split, cond_dim, config.hidden,
                              config.lstm_layers, adj, config.gcn_features, config.gcn_layers)
            steps.append(FlowStep(nodes, channels, AffineCoupling(split, net, config.scale_eps)))
        self.flow = Glow(steps)

    # -- configuration -------------------------------------------------------------------
    @property
    def history(self) -> int:
        return self.config.history

    def set_bf16(self, enabled: bool) -> None:
        """Run the LSTMs and graph convolutions under bfloat16 autocast (log-dets stay fp32)."""
        for mod in self.modules():
            if isinstance(mod, CouplingNet):
                mod.bf16 = enabled
        self._bf16 = enabled

    def initial_state(self, batch_size: int) -> State:
        """Zero (h, c) per coupling, each (lstm_layers, B, hidden)."""
        ref = self.mean
        shape = (self.config.lstm_layers, batch_size, self.config.hidden)
        return tuple((ref.new_zeros(shape), ref.new_zeros(shape)) for _ in self.flow.steps)

    # -- helpers --------------------------------------------------------------------------
    def _standardise(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def _to_nodes(self, pose: torch.Tensor) -> torch.Tensor:
        return pose.reshape(*pose.shape[:-1], self.nodes, self.channels)

    def _check(self, clips: torch.Tensor, name: str) -> None:
        if clips.shape[-1] != self.dim:
            raise GraphMoGlowError(f"{name} has {clips.shape[-1]} channels; this model expects {self.dim}")

    def _conditioning(self, xs: torch.Tensor, mask: Optional[torch.Tensor]) -> torch.Tensor:
        """Standardised window xs (B, T, D) -> conditioning (B, T-H, P) of frames H..T-1."""
        b, t, _ = xs.shape
        h, m = self.history, self.n_joints
        pose = xs[..., : self.pose_dim].reshape(b, t, m, 3)
        control = xs[..., self.pose_dim :]
        if self.training and self.config.marker_dropout > 0:
            drop = torch.rand(b, t, m, device=xs.device) < self.config.marker_dropout
            mask = ~drop if mask is None else mask & ~drop
        if mask is not None:
            mask = mask.to(torch.bool)
            if self.config.mask_fill == "zero":
                fill = (-self.mean[: self.pose_dim] / self.std[: self.pose_dim]).reshape(m, 3)
            else:
                fill = pose.new_zeros(m, 3)
            pose = torch.where(mask[..., None], pose, fill.expand_as(pose))
        if self.config.mask_channel:
            ind = pose.new_ones(b, t, m, 1) if mask is None else mask[..., None].to(pose.dtype)
            pose = torch.cat([pose, ind], dim=-1)
        # Unfold windows lazily: hist[:, i] = frames i..i+H-1 for target frame i+H.
        hist = pose[:, :-1].unfold(1, h, 1).movedim(-1, 2)  # (B, T-H, H, M, c)
        ctrl = control.unfold(1, h + 1, 1).movedim(-1, 2).reshape(b, t - h, -1)  # (B, T-H, 3(H+1))
        if self.training and self.config.history_dropout > 0:
            keep = torch.rand(b, t - h, h, 1, 1, device=xs.device) >= self.config.history_dropout
            if self.config.mask_channel:
                # Dropping a frame zeroes its poses; the indicator says what was observed.
                hist = torch.cat([hist[..., :3] * keep, hist[..., 3:]], dim=-1)
            else:
                hist = hist * keep
        if self.encoder is not None:
            c = hist.shape[-1]
            with torch.autocast(xs.device.type, dtype=torch.bfloat16, enabled=getattr(self, "_bf16", False)):
                feat = self.encoder(hist.reshape(b * (t - h), h, m, c))
            feat = feat.to(xs.dtype).reshape(b, t - h, -1)
        else:
            feat = hist.reshape(b, t - h, -1)
        return torch.cat([feat, ctrl], dim=-1)

    def _log_jacobian_std(self) -> torch.Tensor:
        return -torch.log(self.std[: self.pose_dim].double()).sum().to(self.std.dtype)

    # -- the API --------------------------------------------------------------------------
    def encode(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None,
               state: Optional[State] = None):
        """Frames t >= H of clips (B, T, D) -> latent z (B, T-H, 3M), log|det dz/dpose_cm|
        (B, T-H) including the standardisation, and the final state."""
        self._check(clips, "clips")
        if clips.shape[-2] <= self.history:
            raise GraphMoGlowError(f"clips have {clips.shape[-2]} frames; need more than history={self.history}")
        xs = self._standardise(clips.to(self.mean.dtype))
        cond = self._conditioning(xs, history_mask)
        target = self._to_nodes(xs[:, self.history :, : self.pose_dim])
        z, logdet, state = self.flow(target, cond, state)
        return z.reshape(*z.shape[:2], self.pose_dim), logdet + self._log_jacobian_std(), state

    def log_prob(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None,
                 state: Optional[State] = None, return_state: bool = False):
        """log p (nats, cm space) of every frame t >= H of clips (B, T, D) -> (B, T - H).

        `state` (default: zero) starts the couplings' LSTMs; ``return_state=True`` also
        returns the state after the last frame."""
        z, logdet, state = self.encode(clips, history_mask, state)
        logp = gaussian_log_prob(z[..., None, :]) + logdet
        return (logp, state) if return_state else logp

    def forward(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Same as `log_prob` (so DistributedDataParallel's hooks see the training pass)."""
        return self.log_prob(clips, history_mask)

    def _step_window(self, history: torch.Tensor, control: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        if history.shape[-2] != self.history:
            raise GraphMoGlowError(f"history has {history.shape[-2]} frames; this model uses {self.history}")
        self._check(history, "history")
        frame = torch.cat([pose, control], dim=-1)[:, None]
        return torch.cat([history, frame], dim=1)

    def _step_mask(self, history_mask: Optional[torch.Tensor], b: int) -> Optional[torch.Tensor]:
        if history_mask is None:
            return None
        ones = torch.ones(b, 1, self.n_joints, dtype=torch.bool, device=history_mask.device)
        return torch.cat([history_mask.to(torch.bool), ones], dim=1)

    def log_prob_step(self, history: torch.Tensor, control: torch.Tensor, pose: torch.Tensor,
                      state: State, history_mask: Optional[torch.Tensor] = None):
        """One frame: history (B, H, D), control (B, 3), pose (B, 3M) -> (logp (B,), state)."""
        window = self._step_window(history, control, pose)
        logp, state = self.log_prob(window, self._step_mask(history_mask, window.shape[0]),
                                    state=state, return_state=True)
        return logp[:, 0], state

    def sample_step(self, history: torch.Tensor, control: torch.Tensor, state: State,
                    temperature: float = 1.0, history_mask: Optional[torch.Tensor] = None,
                    z: Optional[torch.Tensor] = None):
        """One generated frame: -> (pose (B, 3M) cm, state).  z (B, 3M) replaces the draw
        from N(0, temperature^2) when given (then `temperature` is ignored)."""
        b = history.shape[0]
        placeholder = history.new_zeros(b, self.pose_dim)  # the target never conditions itself
        window = self._step_window(history, control, placeholder)
        xs = self._standardise(window.to(self.mean.dtype))
        cond = self._conditioning(xs, self._step_mask(history_mask, b))
        if z is None:
            z = torch.randn(b, self.pose_dim, device=xs.device, dtype=xs.dtype) * temperature
        zn = self._to_nodes(z.to(xs.dtype))[:, None]
        x, _, state = self.flow.inverse(zn, cond, state)
        pose = x.reshape(b, self.pose_dim) * self.std[: self.pose_dim] + self.mean[: self.pose_dim]
        return pose, state

    @torch.no_grad()
    def data_init(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None) -> None:
        """ActNorm's data-dependent initialisation from one batch (no-op once initialised).

        Training calls it once on the first *global* batch; under DDP rank 0 calls it and
        broadcasts, so every replica starts from the same normalisation."""
        was = self.training
        self.train()
        self.log_prob(clips, history_mask)
        self.train(was)


def build_model(config: ModelConfig, skeleton: Skeleton, mean: Any, std: Any) -> MotionFlow:
    """The flow for `config.model` (mg, smg, stmg) on `skeleton`, standardising with mean/std."""
    return MotionFlow(config, skeleton, np.asarray(mean), np.asarray(std))


__all__ = ["MODELS", "ModelConfig", "MotionFlow", "State", "build_model", "nll_stats"]
