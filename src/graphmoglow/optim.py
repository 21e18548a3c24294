"""The optimiser of a training run: Adam, its learning-rate schedule and one step.

Where it sits: `graphmoglow.train`'s loop calls `make_optimizer` once and `train_step` on
every batch; `broadcast_module` copies rank 0's weights to every rank under ``torchrun``.
Learning rate: MoGlow's "Noam" schedule (lr = base * (s+1) / warmup during warm-up, then
base * sqrt(warmup / (s+1)), never below `lr_floor`), or a cosine sized to the run
(`TrainConfig.schedule`), both `lr_factor`.  Gradients are clipped by value then by norm
(`TrainConfig.clip_value`, `clip_norm`), as MoGlow does; the loss is the NLL in nats per
pose dimension (cm space).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from .config import TrainConfig
from .models import MotionFlow


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Multiplier of the base lr at (0-based) step `step` under ``cfg.schedule``."""
    s = step + 1
    if s <= cfg.warmup:
        return s / cfg.warmup
    floor = cfg.lr_floor / cfg.lr
    if cfg.schedule == "cosine":
        p = min(1.0, (s - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
        return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * p))
    return max(math.sqrt(cfg.warmup / s), floor)


def make_optimizer(model: nn.Module, cfg: TrainConfig):
    """Adam at ``cfg.lr`` and its LambdaLR schedule (`lr_factor`).  The schedule reads the
    config through a one-element list, which a time budget updates once it has fixed the
    run's length (a plain closure, so the scheduler's state_dict stays weights-only)."""
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    follows = [cfg]

    def factor(step: int) -> float:
        return lr_factor(step, follows[0])

    factor.follows = follows  # type: ignore[attr-defined]
    return opt, torch.optim.lr_scheduler.LambdaLR(opt, factor)


def train_step(model: MotionFlow, module: nn.Module, opt: torch.optim.Optimizer, sched: Any,
               batch: torch.Tensor, cfg: TrainConfig) -> float:
    """One optimiser step on `batch` (raw cm windows).  `module` is the model or its DDP
    wrapper (whose forward is `log_prob`).  Returns the loss (nats/dim) before the step;
    raises on a non-finite loss *before* touching any parameter."""
    model.train()
    opt.zero_grad(set_to_none=True)
    loss = -module(batch).mean() / model.pose_dim
    value = float(loss.detach())
    if not math.isfinite(value):
        raise FloatingPointError(value)
    loss.backward()
    if cfg.clip_value > 0:
        torch.nn.utils.clip_grad_value_(model.parameters(), cfg.clip_value)
    if cfg.clip_norm > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip_norm)
    opt.step()
    sched.step()
    return value


def broadcast_module(model: nn.Module) -> None:
    """Copy rank 0's parameters and buffers (ActNorm's init included) to every rank."""
    import torch.distributed as dist

    for t in list(model.parameters()) + list(model.buffers()):
        dist.broadcast(t.data, src=0)
