"""Tiny MG / SMG / STMG flows for the generation and reconstruction tests (seconds, untrained but not trivial).

ActNorm is initialised from synthetic walking data so that the flows map to sensible scales.
"""

from __future__ import annotations

import numpy as np
import torch

from graphmoglow import skeleton as sk
from graphmoglow.models import ModelConfig, build_model

from motion_fixtures import walking_clips


def tiny_model(kind: str = "mg", history: int = 4, seed: int = 0, lstm_layers: int = 1):
    rng = np.random.default_rng(seed)
    data = walking_clips(8, 16, rng)
    flat = data.reshape(-1, data.shape[-1])
    cfg = ModelConfig(model=kind, flow_steps=2, hidden=8, lstm_layers=lstm_layers, history=history, gcn_features=4,
                      gcn_layers=1, stgcn_features=4, stgcn_layers=1, temporal_kernel=3, history_dropout=0.0)
    torch.manual_seed(seed)
    model = build_model(cfg, sk.BANDAI21, flat.mean(0), flat.std(0) + 1e-3)
    model.data_init(torch.from_numpy(data))
    # The couplings' last layers start at zero (identity flow, history ignored); nudge every
    # parameter so that the conditioning matters, as it does in a trained model.
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    model.eval()
    return model, data


def write_checkpoint(path, model, fps: float = 20.0) -> None:
    """A checkpoint as `graphmoglow train` writes it, for the command-line tests."""
    from graphmoglow.checkpoint import save_checkpoint
    from graphmoglow.config import TrainConfig

    save_checkpoint(path, model, TrainConfig(), 0, None, None, float("nan"), {"fps": fps}, 0.0)


def write_prepared(root, clips_by_split: dict, mean, std, fps: float = 20.0, window: int = 16) -> None:
    """A prepared data folder (docs/FORMATS.md) from lists of full clips per split."""
    import json
    from pathlib import Path

    from graphmoglow.atomic import save_npz
    from graphmoglow.data import SplitArrays

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for split in ("train", "val", "test"):
        clips = clips_by_split.get(split, clips_by_split["test"])
        arrays = SplitArrays.build(list(clips), [f"{split}{i}" for i in range(len(clips))],
                                   [np.zeros(3)] * len(clips), window, 0.5)
        save_npz(root / f"{split}.npz", **arrays.arrays())
    meta = {"skeleton": sk.BANDAI21.to_dict(), "fps": fps, "units": "cm", "window": window, "overlap": 0.5,
            "mean": list(map(float, mean)), "std": list(map(float, std)), "splits": {}, "version": 1}
    (root / "meta.json").write_text(json.dumps(meta))


class TensorSpy:
    """A flow wrapper that records the (dtype, device) of every tensor going into or coming
    out of ``initial_state``, ``sample_step`` and ``log_prob_step`` (and the poses
    ``sample_step`` returns), so a test can prove that nothing was built in another dtype or
    on another device than the model's."""

    def __init__(self, model):
        self.model = model
        self.seen: list[tuple[torch.dtype, torch.device]] = []
        self.sampled: list[torch.Tensor] = []

    def __getattr__(self, name):
        return getattr(self.model, name)

    def _record(self, obj) -> None:
        if isinstance(obj, torch.Tensor):
            self.seen.append((obj.dtype, obj.device))
        elif isinstance(obj, (tuple, list)):
            for o in obj:
                self._record(o)
        elif isinstance(obj, dict):
            for o in obj.values():
                self._record(o)

    def initial_state(self, batch_size):
        state = self.model.initial_state(batch_size)
        self._record(state)
        return state

    def sample_step(self, *args, **kwargs):
        self._record((args, kwargs))
        pose, state = self.model.sample_step(*args, **kwargs)
        self._record((pose, state))
        self.sampled.append(pose.detach().clone())
        return pose, state

    def log_prob_step(self, *args, **kwargs):
        self._record((args, kwargs))
        out = self.model.log_prob_step(*args, **kwargs)
        self._record(out)
        return out

    def float_dtypes(self) -> set:
        return {d for d, _ in self.seen if d.is_floating_point}

    def devices(self) -> set:
        return {dev for _, dev in self.seen}
