"""MG (MoGlow), SMG and STMG: conditional normalizing flows over poses, and their API.

Where it sits: built from `flows` (invertible layers) and `nets` (conditioning networks);
used by `train`, `sampling`, `reconstruct` and `evaluate` through the API in
docs/FORMATS.md (`build_model`, `log_prob`, `log_prob_step`, `sample_step`,
`initial_state`, `history`).

Data and likelihood.  Inputs and outputs are raw features in cm, MoGlow's layout (see
`graphmoglow.features`).  The model standardises internally with the buffers `mean`/`std`
(from the prepared meta.json), because the flow trains best on unit-scale inputs while
every caller should see cm.  Log-likelihoods are in the data (cm) space: the
standardisation x -> (x - mean) / std adds -sum(log std) over the 3M pose channels per frame.
The std is floored at `ModelConfig.min_std` (see there) when the model is built.

Layouts.  ``flat`` (MoGlow, default for MG): one node with the 3M pose values as channels;
the coupling splits channels [0, 3M//2) / [3M//2, 3M).  ``graph`` (SMG, STMG; optional for
MG as an ablation): M nodes x 3 channels, every layer keeps node identity (ActNorm per node
and channel, one 3x3 1x1-conv shared by the nodes, coupling split per node: channel 0 of
every node is X_b1, channels 1-2 are transformed).  This is the only reading in which
Eq. 11's S-GCN on X_b1 convolves a signal that lives on the skeleton graph.

Conditioning of target frame t: the H previous poses (frames t-H..t-1) and the controls of
frames t-H..t, computed by the model's `nets.conditioning.HistoryEncoder` (``model.encoder``:
mask fill, history and marker dropout, precision; read its docstring).  MG feeds the
flattened standardised history to each coupling's LSTM; STMG replaces it with the features
of one ST-GCN shared by all steps (Eq. 12), and SMG uses the same ST-GCN with its temporal
convolution off (kernel 1, Sec. IV-B).  The history is unfolded per batch from the
(B, T, D) window, never for the whole data set.

Missing markers.  `history_mask` (B, T, M), True = observed; hidden history markers are
filled as `ModelConfig.mask_fill` says before they condition anything.  Frames being
scored are never masked.

Precision.  ``bf16`` (`build_model(..., bf16=True)`, or `MotionFlow.set_bf16` on a built or
loaded model) runs the graph convolutions and LSTMs under bfloat16 autocast; standardisation,
ActNorm, the 1x1 convs, the coupling's affine maps and every log-det stay in float32.

Recurrent state.  ``State`` is a tuple with one (h, c) pair per coupling; `log_prob` starts
every window from the zero state at frame H, exactly what `initial_state` returns, so
chaining `log_prob_step` reproduces `log_prob`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Optional, cast

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import nn

from .errors import GraphMoGlowError
from .features import split
from .flows import AffineCoupling, FlowStep, Glow, gaussian_log_prob
from .nets.conditioning import MASK_FILLS, HistoryEncoder
from .nets.graph import kernel_scales, partition_adjacency
from .nets.recurrent import CouplingNet, LSTMState, SplitConditioning
from .nets.stgcn import STGCN
from .skeleton import Skeleton

#: The model's recurrent state: one LSTM (h, c) per coupling, each (lstm_layers, B, hidden).
State = tuple[LSTMState, ...]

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
        mask_fill: what hidden history markers read as: "mean" (the training mean, 0 after
            standardisation: the value history dropout trains the model on) or "zero" (0 cm
            in the root frame, the paper's literal protocol).  Only used at inference with
            hidden markers (and with `marker_dropout`), so it may be changed on a trained
            model.  Default "mean": on the Bandai validation split with the right arm hidden
            it slid far less (footstep v95 26 vs 60 cm/s STMG, 34 vs 96 MG; docs/RESULTS.md).
        mask_channel: append the observed indicator per node to the history input.
        scale_eps: floor of the coupling's sigmoid scale.
        min_std: the floor (cm; rad/frame for the rotational control) the model applies to
            the std it standardises with, so a constant channel (e.g. the hips' horizontal
            position in the root frame) cannot divide by zero.  This is the floor that acts:
            meta.json's std is already floored at `data.STD_FLOOR` (1e-3, the statistics'
            own floor, applied when the data is prepared), and the default 1e-2 lies above
            it; `MotionFlow.std` = max(meta std, min_std).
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
    mask_fill: str = "mean"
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
        if self.mask_fill not in MASK_FILLS:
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


class MotionFlow(nn.Module):
    """Conditional flow p(pose_t | poses t-H..t-1, controls t-H..t) over raw cm features.

    Holds the standardisation (buffers `mean`, `std`), the layout (flat or graph nodes),
    the history conditioning (`encoder`, a `nets.conditioning.HistoryEncoder`) and the flow
    (`flow`, a `flows.Glow`), and is the API the rest of the package uses.

    Arguments:
        config: the `ModelConfig`.
        skeleton: the skeleton (graph, joint count).
        mean: per-channel mean (D,) of the training features, cm.
        std: per-channel std (D,), cm; floored at `config.min_std`.
        bf16: run the graph convolutions and LSTMs under bfloat16 autocast.
    """

    def __init__(self, config: ModelConfig, skeleton: Skeleton, mean: np.ndarray, std: np.ndarray,
                 bf16: bool = False):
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
        nodes, channels = (1, self.pose_dim) if self.layout == "flat" else (m, 3)
        split_channels = channels // 2 if self.layout == "flat" else 1
        self.nodes, self.channels = nodes, channels
        blocks = None
        if config.resolved_history_net() == "stgcn":
            blocks = STGCN(partition_adjacency(skeleton, config.stgcn_scale), 3 + int(config.mask_channel),
                           config.stgcn_features, config.stgcn_layers, config.resolved_temporal_kernel())
        self.encoder = HistoryEncoder(m, config.history, blocks, config.mask_fill, config.mask_channel,
                                      config.history_dropout, config.marker_dropout, bf16)
        scales = config.kernel_scales or kernel_scales(config.flow_steps)
        steps = []
        for k in range(config.flow_steps):
            adj = None if config.model == "mg" else partition_adjacency(skeleton, scales[k])
            net = CouplingNet(nodes, split_channels, channels - split_channels, self.encoder.out_dim,
                              config.hidden, config.lstm_layers, adj, config.gcn_features, config.gcn_layers, bf16)
            steps.append(FlowStep(nodes, channels, AffineCoupling(split_channels, net, config.scale_eps)))
        self.flow = Glow(steps)

    # -- configuration -------------------------------------------------------------------
    @property
    def history(self) -> int:
        """H, past frames conditioning each frame."""
        return self.config.history

    @property
    def bf16(self) -> bool:
        """Whether the graph convolutions and LSTMs run under bfloat16 autocast."""
        return self.encoder.bf16

    def set_bf16(self, enabled: bool) -> None:
        """Switch bfloat16 autocast of the ST-GCN, S-GCNs and LSTMs (log-dets stay float32).

        The one way to change the precision chosen at construction, e.g. for a model
        loaded from a checkpoint (which is built in float32)."""
        self.encoder.bf16 = enabled
        for mod in self.modules():
            if isinstance(mod, CouplingNet):
                mod.bf16 = enabled

    def initial_state(self, batch_size: int) -> State:
        """Zero (h, c) per coupling, each (lstm_layers, B, hidden)."""
        ref = self.mean
        shape = (self.config.lstm_layers, batch_size, self.config.hidden)
        return tuple((ref.new_zeros(shape), ref.new_zeros(shape)) for _ in self.flow.steps)

    # -- standardisation and layout -------------------------------------------------------
    def _standardise(self, x: torch.Tensor) -> torch.Tensor:
        """Raw features (..., D) in cm -> standardised."""
        return (x - self.mean) / self.std

    def _to_nodes(self, pose: torch.Tensor) -> torch.Tensor:
        """Poses (..., M, 3) -> (..., V, C) in the flow's layout (flat: V = 1, C = 3M)."""
        return pose.reshape(*pose.shape[:-2], self.nodes, self.channels)

    def _log_jacobian_std(self) -> torch.Tensor:
        """log |det| of the standardisation of one pose: -sum log std over the 3M channels."""
        return -torch.log(self.std[: self.pose_dim].double()).sum().to(self.std.dtype)

    def _check(self, clips: torch.Tensor, name: str) -> None:
        if clips.shape[-1] != self.dim:
            raise GraphMoGlowError(f"{name} has {clips.shape[-1]} channels; this model expects {self.dim}")

    def _conditioning(self, xs: torch.Tensor, history_mask: Optional[torch.Tensor]) -> torch.Tensor:
        """Standardised window xs (B, T, D) -> conditioning (B, T-H, P) of frames H..T-1."""
        pose, control = split(xs)
        mean, _ = split(self.mean)
        std, _ = split(self.std)
        return self.encoder(pose, control, history_mask, -mean / std)

    # -- the API --------------------------------------------------------------------------
    def encode(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None,
               state: Optional[State] = None, history_from: Optional[torch.Tensor] = None,
               varying: Optional[tuple[torch.Tensor, dict]] = None) -> tuple[torch.Tensor, torch.Tensor, State]:
        """Frames t >= H of clips (B, T, D) -> latent z (B, T-H, 3M), log|det dz/dpose_cm|
        (B, T-H) including the standardisation, and the state after the last frame.

        `history_mask` (B, T, M) bool, True = observed; `state` (default: zero) starts the
        couplings' LSTMs at frame H; `history_from` (B, T, D, default: clips) is what the
        history conditioning is read from (`impute`'s "local" objective passes a detached copy).
        `varying`: (mask (B, T, D) bool of the entries that may change between the calls sharing
        the dict, that dict): an MG's couplings then project the rest of the conditioning once
        (`nets.recurrent.SplitConditioning`; same values up to float rounding)."""
        self._check(clips, "clips")
        if clips.shape[-2] <= self.history:
            raise GraphMoGlowError(f"clips have {clips.shape[-2]} frames; need more than history={self.history}")
        if history_from is not None and history_from.shape != clips.shape:
            raise GraphMoGlowError(f"history_from {tuple(history_from.shape)} does not fit clips {tuple(clips.shape)}")
        xs = self._standardise(clips.to(self.mean.dtype))
        past = xs if history_from is None else self._standardise(history_from.to(self.mean.dtype))
        cond = self._conditioning(past, history_mask)
        if varying is not None and history_mask is None:
            cond = self._split(cond, *varying)
        target = self._to_nodes(split(xs[:, self.history :])[0])
        z, logdet, new_state = self.flow(target, cond, state)
        return z.reshape(*z.shape[:2], self.pose_dim), logdet + self._log_jacobian_std(), cast(State, new_state)

    def _split(self, cond: torch.Tensor, mask: torch.Tensor, cache: dict) -> Any:
        """`cond` (B, T-H, P) as a `SplitConditioning` whose varying columns are those a varying
        entry of the window (`mask`, B x T x D) reaches: MG's flattened history only (an ST-GCN
        mixes every entry into its features), and where at most half the columns vary."""
        if self.encoder.blocks is not None or self.encoder.mask_channel:
            return cond
        if "columns" not in cache:
            h, t = self.history, mask.shape[1]
            pose, control = split(mask.to(torch.bool).any(dim=0))  # (T, M, 3), (T, 3)
            pose = pose.reshape(t, -1)
            hist = torch.stack([pose[s : s + t - h].any(dim=0) for s in range(h)])  # (H, 3M): slot s, entry
            ctrl = torch.stack([control[s : s + t - h].any(dim=0) for s in range(h + 1)])  # (H + 1, 3)
            cols = torch.cat([hist.reshape(-1), ctrl.reshape(-1)]).nonzero()[:, 0]
            cache["columns"] = cols.to(cond.device) if len(cols) <= cond.shape[-1] // 2 else None
        cols = cache["columns"]
        return cond if cols is None else SplitConditioning(cond, cols, cache)

    def log_prob_and_state(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None,
                           state: Optional[State] = None, history_from: Optional[torch.Tensor] = None,
                           varying: Optional[tuple[torch.Tensor, dict]] = None) -> tuple[torch.Tensor, State]:
        """`log_prob` and the state after the last frame (to go on scoring the take from there)."""
        z, logdet, state = self.encode(clips, history_mask, state, history_from, varying)
        return gaussian_log_prob(z[..., None, :]) + logdet, state

    def log_prob(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None,
                 state: Optional[State] = None, history_from: Optional[torch.Tensor] = None,
                 varying: Optional[tuple[torch.Tensor, dict]] = None) -> torch.Tensor:
        """log p (nats, cm space) of every frame t >= H of clips (B, T, D) -> (B, T - H).

        `history_mask` (B, T, M) bool, True = observed; `state` (default: zero) starts the
        couplings' LSTMs at frame H; `history_from`, `varying`: see `encode`."""
        return self.log_prob_and_state(clips, history_mask, state, history_from, varying)[0]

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
                      state: State, history_mask: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, State]:
        """One frame: history (B, H, D), control (B, 3), pose (B, 3M) cm, the state before
        the frame, history_mask (B, H, M) -> (log p (B,) nats, the state after the frame)."""
        window = self._step_window(history, control, pose)
        logp, state = self.log_prob_and_state(window, self._step_mask(history_mask, window.shape[0]), state)
        return logp[:, 0], state

    def sample_step(self, history: torch.Tensor, control: torch.Tensor, state: State,
                    temperature: float = 1.0, history_mask: Optional[torch.Tensor] = None,
                    z: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, State]:
        """One generated frame: history (B, H, D), control (B, 3) -> (pose (B, 3M) cm, state).

        z (B, 3M) replaces the draw from N(0, temperature^2) when given (then `temperature`
        is ignored)."""
        b = history.shape[0]
        placeholder = history.new_zeros(b, self.pose_dim)  # the target never conditions itself
        window = self._step_window(history, control, placeholder)
        xs = self._standardise(window.to(self.mean.dtype))
        cond = self._conditioning(xs, self._step_mask(history_mask, b))
        if z is None:
            z = torch.randn(b, self.pose_dim, device=xs.device, dtype=xs.dtype) * temperature
        zn = self._to_nodes(z.to(xs.dtype).reshape(b, self.n_joints, 3))[:, None]
        x, _, new_state = self.flow.inverse(zn, cond, state)
        pose = x.reshape(b, self.pose_dim) * self.std[: self.pose_dim] + self.mean[: self.pose_dim]
        return pose, cast(State, new_state)

    @torch.no_grad()
    def data_init(self, clips: torch.Tensor, history_mask: Optional[torch.Tensor] = None) -> None:
        """ActNorm's data-dependent initialisation from one batch (no-op once initialised).

        Training calls it once on the first *global* batch; under DDP rank 0 calls it and
        broadcasts, so every replica starts from the same normalisation."""
        was = self.training
        self.train()
        self.log_prob(clips, history_mask)
        self.train(was)


def build_model(config: ModelConfig, skeleton: Skeleton, mean: ArrayLike, std: ArrayLike,
                bf16: bool = False) -> MotionFlow:
    """The flow for `config.model` (mg, smg, stmg) on `skeleton`, standardising with mean/std
    (D,) cm; `bf16` = bfloat16 autocast for the graph convolutions and LSTMs."""
    return MotionFlow(config, skeleton, np.asarray(mean), np.asarray(std), bf16)


__all__ = ["MODELS", "ModelConfig", "MotionFlow", "State", "build_model"]
