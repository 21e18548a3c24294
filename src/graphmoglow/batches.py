"""Training batches of a prepared split: which windows each step trains on, and their augmentation.

Where it sits: between `graphmoglow.data`'s lazy `WindowDataset` and the training loop
(`graphmoglow.train`): `WindowBatches` gives the window indices of step s (a seeded
`DistributedSampler` permutation per epoch, each rank its share), `augment` slices those
windows and mirrors, time-reverses and perturbs them; `validation_windows` are what a run
validates on (time-reversed for a run of the reversed direction).  Both depend on nothing but the run's
seed, the step and the window index, so a resumed run sees the same batches.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import GraphMoGlowError
from .features import mirror, reverse, split
from .skeleton import Skeleton

if TYPE_CHECKING:
    from .data import WindowDataset


class WindowBatches:
    """Deterministic batches: the windows and augmentation of step s depend only on s.

    Arguments:
        n: number of training windows.
        batch_size: global batch size.
        seed: run seed.
        world: DDP world size; rank: this process's rank.
    """

    def __init__(self, n: int, batch_size: int, seed: int, world: int = 1, rank: int = 0):
        if batch_size % world:
            raise GraphMoGlowError(f"batch_size {batch_size} is not divisible by {world} processes")
        if n < batch_size:
            raise GraphMoGlowError(f"only {n} training windows for a batch of {batch_size}")
        from torch.utils.data import DistributedSampler

        self.local = batch_size // world
        self.sampler = DistributedSampler(range(n), num_replicas=world, rank=rank, shuffle=True,
                                          seed=seed, drop_last=True)
        self.per_epoch = len(self.sampler) // self.local
        self._epoch, self._order = -1, np.zeros(0, dtype=np.int64)

    def indices(self, step: int) -> np.ndarray:
        epoch, i = divmod(step, self.per_epoch)
        if epoch != self._epoch:
            self.sampler.set_epoch(epoch)
            self._epoch, self._order = epoch, np.fromiter(iter(self.sampler), dtype=np.int64)
        return self._order[i * self.local : (i + 1) * self.local]


def augment(windows: WindowDataset, idx: np.ndarray, step: int, cfg: Any, skeleton: Skeleton) -> np.ndarray:
    """The windows `idx` of `windows`, each mirrored / reversed with p = 0.5 and with the pose
    noise (`noise_cm`) added, all decided by (seed, step, window index) so that a resumed run
    sees the same batches.  A reversed window is reversed with the true step into its first
    frame (`WindowDataset.with_frame_before`), so every control it carries is a real one."""
    out = windows.batch(idx).copy()
    always = getattr(cfg, "direction", "both") == "reversed"
    speed = float(getattr(cfg, "time_scale", 0.0))
    if not (cfg.mirror or cfg.reverse or cfg.noise_cm > 0 or always or speed > 0):
        return out
    pose_dim = skeleton.pose_dim
    for b, i in enumerate(idx):
        rng = np.random.default_rng([cfg.seed, step, int(i)])
        u = rng.random(2)
        reversing = always or (cfg.reverse and u[1] < 0.5)
        v = rng.random(2) if speed > 0 else (1.0, 0.0)  # drawn only when on: old runs keep their batches
        if v[0] < 0.5:
            x = time_scaled(windows, int(i), 1.0 + speed * (2.0 * v[1] - 1.0), before=int(reversing))
        else:
            x = windows.with_frame_before(int(i)) if reversing else out[b]
        if cfg.mirror and u[0] < 0.5:
            x = mirror(x, skeleton)
        if reversing:
            x = _reversed_window(x, out.shape[1])
        out[b] = x
        if cfg.noise_cm > 0:
            out[b, :, :pose_dim] += rng.normal(0.0, cfg.noise_cm, size=out[b, :, :pose_dim].shape)
    return out


def time_scaled(windows: WindowDataset, i: int, speed: float, before: int = 0) -> np.ndarray:
    """Window i's W frames, and `before` frames before it (1: a reversal's true first step),
    resampled from its clip at `speed` source frames per frame: poses linearly interpolated, the
    root's per-frame controls interpolated and multiplied by the speed actually used (lowered to
    what the clip holds where it is too short)."""
    length = windows.index.window + before
    need = int(np.ceil((length - 1) * speed)) + 1
    seg = windows.span(i, need, before=before)
    if len(seg) < 2:
        return np.repeat(seg[:1], length, axis=0)
    speed = min(speed, (len(seg) - 1) / (length - 1))
    t = np.arange(length) * speed
    k = np.minimum(t.astype(np.int64), len(seg) - 2)
    f = (t - k)[:, None]
    x = seg[k] * (1.0 - f) + seg[k + 1] * f
    split(x)[1][...] *= speed  # the controls (a view)
    return x.astype(seg.dtype)


def validation_windows(val: "WindowDataset", n: int, direction: str = "both") -> np.ndarray:
    """At most `n` validation windows, evenly spaced; time-reversed (with the true step into
    each window's first frame) for a run of the reversed direction."""
    ids = np.arange(len(val)) if n <= 0 or len(val) <= n else np.linspace(0, len(val) - 1, n).round().astype(np.int64)
    if direction != "reversed":
        return val.batch(ids)
    out = val.batch(ids).copy()
    for b, i in enumerate(ids):
        out[b] = _reversed_window(val.with_frame_before(int(i)), out.shape[1])
    return out


def _reversed_window(x: np.ndarray, w: int) -> np.ndarray:
    """`WindowDataset.with_frame_before`'s (W + 1, D) -- or (W, D) where the clip has no frame
    before -- time-reversed to W frames, with the true step into the first frame where there is one."""
    return reverse(x[1:], before=split(x[0])[1]) if len(x) > w else reverse(x)
