"""Fillers over windows of frames t-h..t+h: the stacked vector's training statistics, the
grouping of frames by window pattern (one small solve per pattern, not per frame) and the
choice of parameters on validation data.

Where it sits: the base of `gaussians` (``gaussian``, ``st_gaussian``), `joint_gaussian` and
`pca` (``pca``, ``td_pca``); built on `base.Filler`.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ...errors import GraphMoGlowError
from .base import Filler, Training, _hidden_error, _training_sequences
from .precision import FrameBlocks

#: Window half-widths searched on validation data when a parameter is left as None.
HALF_WIDTHS = (0, 1, 2, 4, 8)


def _window_stats(poses: list[np.ndarray], half_width: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean (L·3M,) and covariance (L·3M, L·3M) of the stacked poses of windows of L = 2h+1 frames.

    `poses` are (T_i, 3M) sequences; every frame whose window lies inside its sequence counts.
    """
    n_win = 2 * half_width + 1
    shift = np.concatenate(poses).mean(axis=0)  # centre first: well-conditioned sums
    total, outer, count = 0.0, 0.0, 0
    for p in poses:
        if len(p) >= n_win:  # (T-L+1, 3M, L) -> rows [x_{t-h}, ..., x_{t+h}]
            x = sliding_window_view(p - shift, n_win, axis=0).transpose(0, 2, 1).reshape(len(p) - n_win + 1, -1)
            total, outer, count = total + x.sum(axis=0), outer + x.T @ x, count + len(x)
    if count < 2:
        raise GraphMoGlowError(f"training data need at least two windows of {n_win} frames (half-width {half_width})")
    mean = total / count
    return np.tile(shift, n_win) + mean, (outer - count * np.outer(mean, mean)) / (count - 1)


_OUTSIDE = 2  # window-pattern code of a frame beyond the sequence (0 = observed, 1 = hidden)


def _control_scale(seqs: list[np.ndarray]) -> np.ndarray:
    """(3,) the factors that give each control the pose coordinates' typical spread (cm), so that
    one ridge treats both alike."""
    frames = np.concatenate(seqs)
    pose_sd = float(np.sqrt(frames[:, :-3].var(axis=0).mean()))
    return pose_sd / np.maximum(frames[:, -3:].std(axis=0), 1e-9)


class _PoseBlocks:
    """A `FrameBlocks` seen through the frames' pose coordinates: each precision block of a fill
    whose frames also hold the controls is cut to its first `p3` rows and columns."""

    def __init__(self, inner: FrameBlocks, p3: int) -> None:
        self.inner, self.p3 = inner, p3

    def add(self, seqs: np.ndarray, frames: np.ndarray, block: np.ndarray) -> None:
        self.inner.add(seqs, frames, block[: self.p3, : self.p3])


class _WindowFiller(Filler):
    """Fillers over windows t-h..t+h (grouped by pattern); subclasses give `_window_predict`, `_grid`.

    Where `controls` is set, each frame's vector is its pose and then its three controls (scaled
    by `control_scale` to the pose's spread) as one more joint that is never hidden: the
    window statistics, and every fill, then condition on the root's motion as well."""

    #: whether the controls join each frame's vector (as always-observed coordinates)
    controls = False

    def __init__(self, half_width: int | None, half_widths: Iterable[int] | None) -> None:
        super().__init__()
        grid = [half_width] if half_width is not None else sorted(set(int(h) for h in (half_widths or HALF_WIDTHS)))
        if not grid or min(grid) < 0:
            raise GraphMoGlowError(f"window half-widths must be >= 0 frames, got {grid}")
        self.half_widths = grid
        self.half_width = 4 if half_width is None else int(half_width)
        self.validation: dict[tuple, float] = {}
        self._poses: list[np.ndarray] | None = None  # training poses; _cache: what they give
        self.control_scale: np.ndarray | None = None  # (3,) where the controls join the frames
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def fit(self, train: Training, val: np.ndarray | None = None, val_mask: np.ndarray | None = None) -> "Filler":
        """Keep the training poses; `val` (N, T, D), `val_mask` (N, T, M) choose parameters left None."""
        seqs = _training_sequences(train)
        self.control_scale = _control_scale(seqs) if self.controls else None
        self._poses = [c[:, :-3] if self.control_scale is None else
                       np.concatenate([c[:, :-3], c[:, -3:] * self.control_scale], axis=1) for c in seqs]
        self.mean_pose = np.concatenate(self._poses).mean(axis=0)
        self._cache = {}
        if val is not None:
            self.choose(val, val_mask)
        return self

    def window_stats(self, half_width: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of the stacked training poses for windows of 2 * half_width + 1 frames."""
        if ("stats", half_width) in self._cache:  # also what `load_arrays` restores
            return self._cache["stats", half_width]
        if self._poses is None:
            raise GraphMoGlowError(f"the {self.name} baseline must be fitted on training data first")
        self._cache["stats", half_width] = _window_stats(self._poses, half_width)
        return self._cache["stats", half_width]

    def _grid(self) -> list[dict]:  # the parameter settings `choose` tries, {attribute: value}
        raise NotImplementedError

    def choose(self, val: np.ndarray, val_mask: np.ndarray | None) -> dict[tuple, float]:
        """Set the parameters with the lowest hidden-marker error on `val` under `val_mask`;
        returns {parameter values: error (cm)} (also kept as `validation`)."""
        grid, self.validation = self._grid(), {}
        for params in grid:
            for name, value in params.items():
                setattr(self, name, value)
            self.validation[tuple(params.values())] = _hidden_error(self, val, val_mask, self.half_width)
        for name, value in zip(grid[0], min(self.validation, key=self.validation.get)):
            setattr(self, name, value)
        return self.validation

    def _window_predict(self, x_obs: np.ndarray, obs: np.ndarray, target: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Frame t's hidden coordinates (F, n_target) from the observed ones of the window (F, n_obs);
        `obs`, `target`: (L·3M,) bool over the stacked vector; `exists`: (L,) frames in the sequence."""
        raise NotImplementedError

    def _window_precision(self, obs: np.ndarray, target: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Precision (n_target, n_target) of frame t's hidden coordinates given the window's
        observed ones (arguments as `_window_predict`); only fillers with a density have one."""
        raise GraphMoGlowError(f"the {self.name} baseline has no precision; use st_gaussian or joint_gaussian")

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int, collect: Any = None) -> None:
        extra = 0 if self.control_scale is None else 3
        if self._require_fit().shape[0] != 3 * m + extra:
            raise GraphMoGlowError(f"fitted on {(self.mean_pose.shape[0] - extra) // 3} joints, clips have {m}")
        if not extra:
            return self._fill_frames(out, mask, m, collect)
        p3 = 3 * m  # the controls as joint m + 1: (pose, scaled controls, controls) and never hidden
        wide = np.concatenate([out[..., :p3], out[..., p3 : p3 + 3] * self.control_scale, out[..., p3:]], axis=-1)
        wide_mask = np.concatenate([mask, np.zeros(mask.shape[:2] + (1,), dtype=bool)], axis=-1)
        self._fill_frames(wide, wide_mask, m + 1, _PoseBlocks(collect, p3) if isinstance(collect, FrameBlocks) else collect)
        out[..., :p3] = wide[..., :p3]

    def _fill_frames(self, out: np.ndarray, mask: np.ndarray, m: int, collect: Any = None) -> None:
        """`_fill_pose` over frames of `m` joints (the controls, where they join, among them)."""
        if self._require_fit().shape[0] != 3 * m:
            raise GraphMoGlowError(f"fitted on {self.mean_pose.shape[0] // 3} joints, clips have {m}")
        h, p3, (n, t) = self.half_width, 3 * m, out.shape[:2]
        code = np.full((n, t + 2 * h, m), _OUTSIDE, dtype=np.int8)
        code[:, h : h + t] = mask
        values = np.zeros((n, t + 2 * h, p3))
        values[:, h : h + t] = out[..., :p3]  # a copy: predictions never read filled-in values
        seq, frame = np.nonzero(mask.any(axis=-1))
        offsets = np.arange(2 * h + 1)
        # group by window pattern: one byte column per 8 joints and frame, + "outside" (lexsort is fast)
        packed = np.concatenate([np.packbits(code == 1, axis=-1), code[..., :1]], axis=-1)
        keys = packed[seq[:, None], frame[:, None] + offsets].reshape(len(seq), -1)
        order = np.lexsort(keys.T)
        starts = np.flatnonzero(np.r_[True, (keys[order][1:] != keys[order][:-1]).any(axis=1)])
        for rows in np.split(order, starts[1:]):
            s, f = seq[rows], frame[rows]
            pattern = code[s[0], f[0] + offsets]  # (L, M)
            obs = np.repeat(pattern.ravel() == 0, 3)
            cols = np.flatnonzero(np.repeat(pattern[h] == 1, 3))
            target = np.zeros_like(obs)
            target[h * p3 + cols] = True
            x = values[s[:, None], f[:, None] + offsets].reshape(len(rows), -1)[:, obs]
            out[s[:, None], f[:, None], cols] = self._window_predict(x, obs, target, pattern[:, 0] != _OUTSIDE)
            if collect is not None:
                block = np.zeros((p3, p3))
                block[np.ix_(cols, cols)] = self._window_precision(obs, target, pattern[:, 0] != _OUTSIDE)
                collect.add(s, f, block)
