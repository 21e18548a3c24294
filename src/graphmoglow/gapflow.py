"""GapFlow: a conditional flow of the hidden markers of a frame given the observed take on both sides.

The autoregressive models (`models.MotionFlow`) see only the past; a gap's far side reaches them
only through `map`'s optimiser.  GapFlow is the density of frame t's pose given everything
observed around it: `nets.context.TwoSidedContext` reads the take with its hidden markers set to
0 and flagged, from t - R to t + R; a K-step Glow (ActNorm -> 1x1 conv -> affine coupling, the
same `flows` layers as MG, flat layout) whose coupling networks are MLPs of (x_b1, context, the
frame's own observed markers and flags) maps the frame's pose to a standard normal.

Observed dimensions and the flow.  One flow has a fixed dimension (3M), but the hidden set
changes from frame to frame.  Training replaces every *observed* coordinate of the flow's input
by standard normal noise, independent of everything: the flow then learns the joint density of
(hidden coordinates | context) x N(0, 1) of the rest, and the hidden coordinates' log density is
the flow's minus the noise's (`log_prob_hidden`, in cm).  Filling draws the latent, inverts the
flow, and keeps the hidden coordinates (`sample_hidden`); the fill is the mean of the draws
(the estimate of the posterior mean), their spread its uncertainty (`reconstruction.gapfill`).

Where it sits: above `flows/` and `nets/`, beside `models`; trained by `gap_train`, used by
`reconstruction.gapfill`; its checkpoint has the format of `checkpoint` with ``kind: gapflow``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np
import torch
from torch import nn

from .flows.coupling import AffineCoupling
from .flows.glow import FlowStep, Glow, gaussian_log_prob
from .nets.context import TwoSidedContext
from .skeleton import Skeleton

LOG_2PI = float(np.log(2 * np.pi))
#: observed coordinates further than this many training standard deviations from the training
#: mean are clamped there before they condition the flow
CLAMP_SD = 20.0


@dataclass
class GapFlowConfig:
    """GapFlow's architecture.

    Arguments:
        width: context channels (the `TwoSidedContext` width).
        dilations: one context block per entry; frame t sees t - sum .. t + sum.
        steps: K, flow steps.
        hidden: units of the coupling MLPs.
        layers: hidden layers of the coupling MLPs.
        mean_head: a linear head on the conditioning predicts the hidden coordinates (their
            conditional mean, trained by its squared error alone: the likelihood sees it as a
            fixed shift); the flow models the residual from it.
        base: ``none``, or ``joint_gaussian``: the joint Gaussian's fill of the hidden markers is
            an input (in place of 0) and the centre the head corrects, so the flow models what
            the linear fill gets wrong; the fitted Gaussian travels in the checkpoint.
    """

    # the defaults are round 9's best variant on validation (v3; docs/log/round-9.md), which still
    # did not beat the joint Gaussian alone
    width: int = 192
    dilations: tuple = (1, 2, 4, 8, 16, 1, 2, 4)
    steps: int = 6
    hidden: int = 384
    layers: int = 2
    mean_head: bool = True
    base: str = "joint_gaussian"

    @property
    def model(self) -> str:
        """The model kind, as headers record it."""
        return "gapflow"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dilations"] = list(self.dilations)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "GapFlowConfig":
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown GapFlow config fields: {', '.join(sorted(unknown))}")
        d = dict(d)
        if "dilations" in d:
            d["dilations"] = tuple(int(v) for v in d["dilations"])
        return cls(**d)


class MLPCoupling(nn.Module):
    """The coupling network: x_b1 (B, T, 1, C1), cond (B, T, P), state -> shift, raw (B, T, 1, C2), state.

    A GELU MLP on [x_b1, cond]; the last layer starts at zero (Glow's identity start).  It has no
    recurrent state: the one it is given is returned as is."""

    def __init__(self, c1: int, c2: int, cond_dim: int, hidden: int, layers: int, bf16: bool = False):
        super().__init__()
        dims = [c1 + cond_dim] + [hidden] * layers
        body: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            body += [nn.Linear(a, b), nn.GELU()]
        self.body = nn.Sequential(*body)
        self.head = nn.Linear(hidden, 2 * c2)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self.c2 = c2
        self.bf16 = bf16

    def forward(self, x1: torch.Tensor, cond: torch.Tensor, state=None):
        h = torch.cat([x1.flatten(-2), cond.to(x1.dtype)], dim=-1)
        with torch.autocast(x1.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            out = self.head(self.body(h))
        out = out.to(x1.dtype)
        shift, raw = out[..., : self.c2], out[..., self.c2 :]
        return shift.unsqueeze(-2), raw.unsqueeze(-2), state


class GapFlow(nn.Module):
    """p(pose_t's hidden coordinates | the observed take around t), for every frame at once.

    ``history`` (10) is not a context length (the context is two-sided, `receptive_field`
    frames each way): it is the span a ``--mask`` without ``--gaps`` hides, the paper's H.

    Arguments:
        config: `GapFlowConfig`.
        skeleton: the skeleton of the data (M joints; feature dim 3M + 3).
        mean, std: (3M + 3,) the data's standardisation (cm), stored as buffers.
        bf16: run the context and coupling networks under bfloat16 autocast.
    """

    def __init__(self, config: GapFlowConfig, skeleton: Skeleton, mean: np.ndarray, std: np.ndarray,
                 bf16: bool = False):
        super().__init__()
        self.config, self.skeleton = config, skeleton
        m = skeleton.n_joints
        self.pose_dim = 3 * m
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean), dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.asarray(std), dtype=torch.float32))
        if self.mean.shape != (self.pose_dim + 3,) or self.std.shape != (self.pose_dim + 3,):
            raise ValueError(f"mean/std must have {self.pose_dim + 3} entries for skeleton {skeleton.name}")
        self.context = TwoSidedContext(self.pose_dim + m + 3 + 1, config.width, config.dilations, bf16)
        cond_dim = config.width + self.pose_dim + m
        # per coordinate, the typical size of what the base fill gets wrong (standardised units; set
        # from training batches by `gap_train`, 1 without a base): the head and the flow work in it
        self.register_buffer("resid_scale", torch.ones(self.pose_dim))
        self.head = nn.Linear(cond_dim, self.pose_dim) if config.mean_head else None
        if self.head is not None:
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)
        c1 = self.pose_dim // 2
        self.flow = Glow([FlowStep(1, self.pose_dim, AffineCoupling(
            c1, MLPCoupling(c1, self.pose_dim - c1, cond_dim, config.hidden, config.layers, bf16)))
            for _ in range(config.steps)])

    history = 10

    @property
    def bf16(self) -> bool:
        return self.context.bf16

    def set_bf16(self, enabled: bool) -> None:
        """Run the networks under bfloat16 autocast (log-dets stay float32)."""
        self.context.bf16 = enabled
        for step in self.flow.steps:
            step.coupling.net.bf16 = enabled

    @property
    def receptive_field(self) -> int:
        return self.context.receptive_field

    def _observed(self, clips: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(standardised take, per-coordinate observed flags, per-joint flags)."""
        xs = (torch.nan_to_num(clips.to(self.mean.dtype)) - self.mean) / self.std
        seen = (~hidden).to(xs.dtype)
        seen3 = seen.repeat_interleave(3, dim=-1)
        return xs, seen3, seen

    def _base(self, base: Optional[torch.Tensor], like: torch.Tensor) -> torch.Tensor:
        """The base fill, standardised pose (B, T, 3M): the given one, or 0 (the mean pose)."""
        if self.config.base == "none":
            return torch.zeros_like(like[..., : self.pose_dim])
        if base is None:
            raise ValueError(f"this GapFlow needs its base fill ({self.config.base}) as `base`")
        return ((base.to(self.mean.dtype) - self.mean) / self.std)[..., : self.pose_dim]

    def conditioning(self, clips: torch.Tensor, hidden: torch.Tensor, base: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B, T, P) per-frame conditioning of the flow: the two-sided context and the frame's own
        observed markers and flags.  `clips` (B, T, 3M + 3) cm (hidden values are ignored, NaN
        allowed), `hidden` (B, T, M) bool, `base` (B, T, 3M + 3) cm the base fill (``config.base``)."""
        xs, seen3, seen = self._observed(clips, hidden)
        filled = torch.where(seen3 > 0, xs[..., : self.pose_dim], self._base(base, xs))
        # clamped: a take far outside the training range (another skeleton's hips, say) gives a
        # far-off but finite fill instead of overflowing the networks
        pose = filled.clamp(-CLAMP_SD, CLAMP_SD)
        inside = torch.ones_like(seen[..., :1])
        ctx = self.context(torch.cat([pose, seen, xs[..., self.pose_dim :], inside], dim=-1))
        return torch.cat([ctx, pose, seen], dim=-1)

    def _hidden_frames(self, hidden: torch.Tensor) -> torch.Tensor:
        return hidden.any(dim=-1)

    def _centre(self, cond: torch.Tensor, base_std: torch.Tensor) -> torch.Tensor:
        """The centre of the hidden coordinates (standardised): the base fill plus the mean head's
        correction (0 without a head)."""
        if self.head is None:
            return base_std
        return base_std + self.resid_scale * self.head(cond)

    def losses(self, clips: torch.Tensor, hidden: torch.Tensor, noise: Optional[torch.Tensor] = None,
               base: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Training's two terms, per hidden coordinate: the negative log-likelihood (nats, cm space)
        and the mean head's squared error (standardised units; 0 without a head)."""
        logp, count, err2 = self._log_prob(clips, hidden, noise, base)
        return -logp.sum() / count.sum(), err2.sum() / count.sum()

    def log_prob_hidden(self, clips: torch.Tensor, hidden: torch.Tensor, noise: Optional[torch.Tensor] = None,
                        base: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Log density (nats, cm space) of the hidden coordinates of every frame with one, given the
        rest; (F,) per such frame, frames in (batch, time) order, and (F,) their hidden coordinate
        counts.  `noise` (B, T, 3M): the standard normal values standing in for the observed
        coordinates (drawn here if None)."""
        logp, count, _ = self._log_prob(clips, hidden, noise, base)
        return logp, count

    def _log_prob(self, clips, hidden, noise, base):
        xs, seen3, _ = self._observed(clips, hidden)
        cond = self.conditioning(clips, hidden, base)
        pose = xs[..., : self.pose_dim]
        if noise is None:
            noise = torch.randn_like(pose)
        sel = self._hidden_frames(hidden)
        base_std = self._base(base, xs)[sel]
        pose, cond, seen3, eps = pose[sel], cond[sel], seen3[sel], noise.to(pose.dtype)[sel]
        centre = self._centre(cond, base_std)
        resid = (pose - centre) / self.resid_scale  # a shift and a fixed scale: log-det -sum log scale
        # the head learns from its squared error only: the likelihood sees it as a fixed shift, so
        # the head stays the regressor of the hidden coordinates and the flow models what is left
        v = torch.where(seen3 > 0, eps, resid.detach() if self.head is not None else resid)
        z, logdet, _ = self.flow(v[None, :, None, :], cond[None])
        logp = gaussian_log_prob(z)[0] + logdet[0]
        noise_logp = (-0.5 * (eps * eps + LOG_2PI) * seen3).sum(-1)
        log_std = (torch.log(self.std[: self.pose_dim] * self.resid_scale) * (1 - seen3)).sum(-1)
        err2 = (resid * resid * (1 - seen3)).sum(-1) if self.head is not None else torch.zeros_like(logp)
        return logp - noise_logp - log_std, (1 - seen3).sum(-1), err2

    @torch.no_grad()
    def sample_hidden(self, clips: torch.Tensor, hidden: torch.Tensor, samples: int,
                      generator: Optional[torch.Generator] = None, temperature: float = 1.0,
                      z: Optional[torch.Tensor] = None, frames: Optional[torch.Tensor] = None,
                      base: Optional[torch.Tensor] = None, chunk: int = 8192) -> torch.Tensor:
        """`samples` draws of every frame with a hidden marker: (S, B, T, 3M + 3) cm, the observed
        values kept exactly, the hidden ones drawn (frames without one are the input's).  Latents:
        `z` (S, F, 3M) for the F frames with a hidden marker in (batch, time) order, or drawn from
        `generator` on the CPU (a seed draws the same latents on every device).  `frames` (B, T)
        bool: draw only these frames (default: every frame with a hidden marker)."""
        cond = self.conditioning(clips, hidden, base)
        sel = self._hidden_frames(hidden) if frames is None else frames & self._hidden_frames(hidden)
        cond_sel = cond[sel]
        base_sel = self._base(base, clips.to(self.mean.dtype))[sel]
        n = cond_sel.shape[0]
        if z is None:
            z = torch.randn((samples, n, self.pose_dim), generator=generator, dtype=torch.float32) * temperature
        if z.shape != (samples, n, self.pose_dim):
            raise ValueError(f"z must be ({samples}, {n}, {self.pose_dim}), got {tuple(z.shape)}")
        z = z.to(device=cond.device, dtype=self.mean.dtype)
        per = max(1, chunk // max(samples, 1))
        out = []
        for a in range(0, n, per):
            c = cond_sel[a : a + per][None].expand(samples, -1, -1)
            v, _, _ = self.flow.inverse(z[:, a : a + per, None, :], c)
            out.append(v[..., 0, :])
        v = torch.cat(out, dim=1) if out else z
        v = v * self.resid_scale + self._centre(cond_sel, base_sel)[None]
        pose_cm = v * self.std[: self.pose_dim] + self.mean[: self.pose_dim]
        draws = torch.nan_to_num(clips.to(self.mean.dtype))[None].repeat(samples, 1, 1, 1)
        hidden3 = hidden.repeat_interleave(3, dim=-1)[sel][None]
        part = draws[:, sel][..., : self.pose_dim]
        draws[:, sel, : self.pose_dim] = torch.where(hidden3, pose_cm, part)
        return draws


    @torch.no_grad()
    def predict_mean(self, clips: torch.Tensor, hidden: torch.Tensor, base: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B, T, 3M + 3) cm: the input with every hidden coordinate set to the mean head's
        prediction (needs ``mean_head``)."""
        if self.head is None:
            raise ValueError("this GapFlow has no mean head")
        cond = self.conditioning(clips, hidden, base)
        base_std = self._base(base, clips.to(self.mean.dtype))
        pred = self._centre(cond, base_std) * self.std[: self.pose_dim] + self.mean[: self.pose_dim]
        out = torch.nan_to_num(clips.to(self.mean.dtype)).clone()
        hidden3 = hidden.repeat_interleave(3, dim=-1)
        out[..., : self.pose_dim] = torch.where(hidden3, pred, out[..., : self.pose_dim])
        return out


def build_gapflow(config: GapFlowConfig, skeleton: Skeleton, mean, std, bf16: bool = False) -> GapFlow:
    return GapFlow(config, skeleton, np.asarray(mean), np.asarray(std), bf16=bf16)
