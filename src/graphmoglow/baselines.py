"""Non-learned baselines for filling hidden markers (numpy/scipy only).

The reconstruction tables compare the flows with these (`graphmoglow.report`, same masks)::

    filler = make_filler("st_gaussian").fit(train, val, val_mask)  # (..., T, D) or [(T_i, D)] clips
    filled = filler.fill(clips, mask)               # (N, T, D), mask (N, T, M) True = hidden

Only hidden pose entries change; observed values and controls come back bit-identical.  Hidden
entries may hold anything, NaN included: they are never read.  All in the root frame, cm.

* ``mean``: the training mean pose (the floor any method must beat).
* ``linear`` / ``cubic``: interpolation over time of each joint coordinate between the frames
  where that joint is observed (``cubic``: scipy's not-a-knot spline); at the ends of a sequence
  we *hold the nearest observed value*; a joint hidden in every frame gets the training mean
  pose if the filler was fitted, else an error.
* ``pca``: gap filling from inter-marker correlations (Gloersen & Federolf 2016): k principal
  components of the training poses fitted by least squares to a frame's observed coordinates,
  the hidden ones read off (default k: 99.9 % of the variance).  Their method also normalises
  and iterates on the gappy recording itself; we fit on separate clean training poses.
* ``gaussian``: the conditional Gaussian (best linear predictor from the training mean and
  covariance): ``x_h = mu_h + S_ho (S_oo + r I)^-1 (x_o - mu_o)``, r = 1e-6 of the mean
  variance because some root-local coordinates are (near) constant.

The methods that see time use a *window*, frames t-h..t+h (h = ``half_width``): the mean and
covariance of its *stacked vector* ((2h+1)·3M coordinates, frame offset major) come from every
training frame whose window lies inside its sequence; near a sequence end the window shrinks
to the frames that exist (the marginal).  ``pca`` and ``gaussian`` are their h = 0 cases.

* ``st_gaussian``: spatio-temporal conditional Gaussian: frame t's hidden coordinates are the
  conditional mean given every observed coordinate of its window, the formula above with r =
  ``ridge_cm2`` (cm^2), computed from the precision ``P = (S + r I)^-1`` as ``x_u = mu_u -
  P_uu^-1 P_uo (x_o - mu_o)`` over the unobserved set u (the same numbers; the solve has the
  size of the hidden entries; below r ~ 1e-6 cm^2 it loses digits).
* ``joint_gaussian``: every hidden coordinate of a take at once: the mode of the product of the
  ``st_gaussian`` window densities over the take (`GaussianField`), one sparse solve per take;
  neighbouring hidden frames inform each other, so observed frames beyond a window reach into
  a gap.  Defaults: `VALIDATED`.
* ``td_pca``: ``pca`` on time-delay embedded frames (the stacked vectors): k components fitted
  to the window's observed coordinates, frame t's hidden ones read off.  This closed form is
  the fixed point of Gloersen & Federolf's iteration (fill, project, refill) for one window.

Parameters left None are chosen on validation data when ``fit`` gets it (lowest hidden-marker
error, `metrics.errors.hidden_marker_error`, over a grid), else take the class default.  Frames
are grouped by window pattern (observed / hidden / outside per offset and joint): one small
solve per distinct pattern, not per frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
import scipy.linalg
from scipy.interpolate import CubicSpline

from .errors import GraphMoGlowError
from .metrics.errors import hidden_marker_error

BASELINES = ("mean", "linear", "cubic", "pca", "gaussian", "st_gaussian", "joint_gaussian", "td_pca")

#: Grids searched on validation data when a parameter is left as None.
HALF_WIDTHS = (0, 1, 2, 4, 8)
RIDGES_CM2 = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
TD_PCA_KS = (5, 10, 20, 40, 80, 120)
PCA_KS = (1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80)
Training = np.ndarray | Sequence[np.ndarray]

#: Parameters chosen on the Bandai validation split (one setting for every gap:
#: scripts/choose_baselines.py, scripts/choose_joint_gaussian.py; docs/RESULTS.md).
VALIDATED = {"st_gaussian": {"half_width": 8, "ridge_cm2": 1e-4},
             "joint_gaussian": {"half_width": 12, "ridge_cm2": 1e-4}}


@dataclass
class FramePrecision:
    """How sure ``st_gaussian`` is of its fill, per frame: the precision (cm^-2) of frame t's
    hidden coordinates given the observed ones of its window (the inverse of their conditional
    covariance, which depends only on the window's pattern of observed / hidden / outside).

    Attributes:
        group: (N, T) int64, the block of each frame; -1 where nothing is hidden.
        blocks: (G, 3M, 3M) float64, zero outside the frame's hidden coordinates.
    """

    group: np.ndarray
    blocks: np.ndarray


@dataclass
class GaussianField:
    """``st_gaussian``'s joint density of a whole take, as a product of its windows' densities:
    ``energy = (1/L) sum_t 1/2 (w_t - mu)^T P (w_t - mu)`` over the windows w_t of frames
    t-h..t+h (L = 2h+1 frames, P the window's precision; a window cut by a take's end has its own
    marginal), the negative log-density up to a constant (the "expected patch log-likelihood" of
    image restoration).  Every coordinate lies in up to L windows, hence 1/L.  Unlike a per-frame
    `FramePrecision` it couples neighbouring hidden frames: tight on fast wiggles along a gap,
    loose on slow drifts.  Only windows that hold a hidden marker are kept.

    Attributes:
        half_width: h.
        frames: (F, 2) int64, (take, centre frame) of the windows kept.
        pattern: (F,) int64, index into `mean` / `precision` (which of the window's frames exist).
        mean: (E, L·3M) float64, window means, zero for frames beyond the take.
        precision: (E, L·3M, L·3M) float64, window precisions, zero for frames beyond the take.
    """

    half_width: int
    frames: np.ndarray
    pattern: np.ndarray
    mean: np.ndarray
    precision: np.ndarray

    def energy(self, pose: "torch.Tensor") -> "torch.Tensor":
        """Negative log-density (nats, up to a constant) of `pose` (B, T, 3M), cm, per take (B,);
        differentiable, computed in float64."""
        import torch

        b, t_len, p3 = pose.shape
        h, dev = self.half_width, pose.device
        total = torch.zeros(b, dtype=torch.float64, device=dev)
        if not len(self.frames):
            return total.to(pose.dtype)
        padded = torch.nn.functional.pad(pose.to(torch.float64), (0, 0, h, h))
        take = torch.as_tensor(self.frames[:, 0], device=dev)
        at = torch.as_tensor(self.frames[:, 1], device=dev)[:, None] + torch.arange(2 * h + 1, device=dev)
        windows = padded[take[:, None], at].reshape(len(take), -1)  # (F, L·3M)
        per_frame = torch.zeros(len(take), dtype=torch.float64, device=dev)
        for e in np.unique(self.pattern):
            rows = torch.as_tensor(np.flatnonzero(self.pattern == e), device=dev)
            d = windows[rows] - torch.as_tensor(self.mean[e], device=dev)
            quad = ((d @ torch.as_tensor(self.precision[e], device=dev)) * d).sum(dim=1)
            per_frame = per_frame.index_copy(0, rows, quad / (2 * (2 * h + 1)))
        return total.index_add(0, take, per_frame).to(pose.dtype)


@dataclass
class TakePrecision:
    """How sure ``joint_gaussian`` is of its fill, jointly: per take, the precision (cm^-2) of
    all its hidden coordinates under `GaussianField`, a sparse (n_i, n_i) matrix over them in
    the order of ``np.repeat(mask[i], 3, axis=-1)``'s True entries (frame, then coordinate).

    Attributes:
        matrices: one ``scipy.sparse.csr_matrix`` per take ((0, 0) where nothing is hidden).
    """

    matrices: list

    def restrict(self, mask: np.ndarray, keep: np.ndarray) -> "TakePrecision":
        """The precision of the entries of `keep` given the others of `mask` (both (N, T, M)),
        i.e. the sub-matrices on `keep`."""
        out = []
        for q, hid, k in zip(self.matrices, mask, keep):
            pick = np.flatnonzero(np.repeat(k, 3, axis=-1)[np.repeat(hid, 3, axis=-1)])
            out.append(q[pick][:, pick].tocsr())
        return TakePrecision(out)


def _check(clips: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Validate (N, T, D) clips against an (N, T, M) hidden mask; returns both as arrays, and M."""
    clips = np.asarray(clips)
    mask = np.asarray(mask)
    if clips.ndim != 3:
        raise GraphMoGlowError(f"clips must be (N, T, D), got shape {clips.shape}")
    if (clips.shape[-1] - 3) % 3 or clips.shape[-1] < 6:
        raise GraphMoGlowError(f"clips have {clips.shape[-1]} channels, not 3 * joints + 3")
    m = (clips.shape[-1] - 3) // 3
    if mask.shape != (*clips.shape[:2], m):
        raise GraphMoGlowError(f"mask has shape {mask.shape}, expected {(*clips.shape[:2], m)}")
    if mask.dtype != bool:
        raise GraphMoGlowError(f"mask must be boolean (True = hidden), got {mask.dtype}")
    observed = np.repeat(~mask, 3, axis=-1)
    if not np.isfinite(clips[..., : 3 * m][observed]).all() or not np.isfinite(clips[..., 3 * m :]).all():
        raise GraphMoGlowError("clips hold NaN or infinite values in observed entries")
    return clips, mask, m


def _training_sequences(train: Training) -> list[np.ndarray]:
    """(T, D) or (..., T, D) training features, or a list of (T_i, D) clips -> [(T_i, D)] float64, checked."""
    if isinstance(train, (list, tuple)):
        seqs = [np.asarray(c, dtype=np.float64) for c in train]
    else:
        arr = np.asarray(train, dtype=np.float64)
        seqs = [arr] if arr.ndim == 2 else list(arr.reshape(-1, *arr.shape[-2:])) if arr.ndim > 2 else []
    widths = {c.shape[-1] if c.ndim == 2 else -1 for c in seqs}
    if len(widths) != 1 or min(widths) < 6 or (min(widths) - 3) % 3:
        raise GraphMoGlowError("training data must be (..., T, 3M + 3) features or a list of (T_i, 3M + 3) clips")
    if not all(np.isfinite(c).all() for c in seqs):
        raise GraphMoGlowError("training data hold NaN or infinite values")
    if sum(len(c) for c in seqs) < 2:
        raise GraphMoGlowError("training data need at least two frames")
    return seqs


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


def _hidden_error(filler: "Filler", val: np.ndarray, val_mask: np.ndarray | None, margin: int) -> float:
    """Mean hidden-marker error (cm) of `filler` on validation clips (N, T, D) under `val_mask`, on
    frames first hidden - `margin` .. last + `margin` (the same for a filler seeing `margin` frames)."""
    if val_mask is None:
        raise GraphMoGlowError(f"choosing the {filler.name} parameters on validation data needs a validation mask")
    val, val_mask, _ = _check(np.asarray(val, dtype=np.float64), val_mask)
    frames = np.flatnonzero(val_mask.any(axis=(0, 2)))
    if not len(frames):
        raise GraphMoGlowError("the validation mask hides nothing")
    crop = slice(max(frames[0] - margin, 0), frames[-1] + margin + 1)
    val, val_mask = val[:, crop], val_mask[:, crop]
    return hidden_marker_error(filler.fill(val, val_mask), val, val_mask)["mean_cm"]


class Filler:
    """Base class: `fit` on training features, then `fill` hidden markers; subclasses set `name`
    (one of `BASELINES`) and implement `_fill_pose`."""

    name = "base"
    #: whether `fill_with_precision` gives how sure each frame's fill is (fillers with a density)
    has_precision = False

    def __init__(self) -> None:
        self.mean_pose: np.ndarray | None = None

    def fit(self, train: Training, val: np.ndarray | None = None, val_mask: np.ndarray | None = None) -> "Filler":
        """Learn from training features (..., T, D) or clips [(T_i, D)]; `val`, `val_mask` tune parameters."""
        self.mean_pose = np.concatenate(_training_sequences(train))[:, :-3].mean(axis=0)
        return self

    def fill(self, clips: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Copy of `clips` (N, T, D) with the hidden markers of `mask` (N, T, M) filled in."""
        clips, mask, m = _check(clips, mask)
        out = np.array(clips, dtype=np.float64, copy=True, order="C")
        if mask.any():
            self._fill_pose(out, mask, m)
        if clips.dtype == np.float32:
            # float32 -> float64 -> float32 is exact, so observed values stay bit-identical.
            out = out.astype(np.float32)
        return out

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int) -> None:
        """Write the hidden pose entries of `out` (N, T, D), in place."""
        raise NotImplementedError

    def _require_fit(self) -> np.ndarray:  # the training mean pose (3M,)
        if self.mean_pose is None:
            raise GraphMoGlowError(f"the {self.name} baseline must be fitted on training data first")
        return self.mean_pose


class MeanPoseFiller(Filler):
    """Hidden markers take the training mean pose."""

    name = "mean"

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int) -> None:
        mean = self._require_fit().reshape(-1, 3)
        if mean.shape[0] != m:
            raise GraphMoGlowError(f"fitted on {mean.shape[0]} joints, clips have {m}")
        n, t, j = np.nonzero(mask)
        for c in range(3):
            out[n, t, 3 * j + c] = mean[j, c]


class InterpolationFiller(Filler):
    """Temporal interpolation of each hidden joint between its observed frames.

    Arguments:
        kind: ``"linear"`` or ``"cubic"``.
    """

    def __init__(self, kind: str = "linear") -> None:
        super().__init__()
        if kind not in ("linear", "cubic"):
            raise GraphMoGlowError(f"unknown interpolation {kind!r}; use linear or cubic")
        self.kind = kind
        self.name = kind

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int) -> None:
        n_frames = out.shape[1]
        t_all = np.arange(n_frames, dtype=np.float64)
        for n, j in zip(*np.nonzero(mask.any(axis=1))):
            hidden = mask[n, :, j]
            obs = np.flatnonzero(~hidden)
            gaps = np.flatnonzero(hidden)
            if obs.size == 0:
                if self.mean_pose is None:
                    raise GraphMoGlowError(f"sequence {n}: joint {j} is hidden in every frame; interpolation needs "
                                           "observations (fit the filler on training data to fall back to the mean pose)")
                out[n, gaps, 3 * j : 3 * j + 3] = self.mean_pose[3 * j : 3 * j + 3]
                continue
            values = out[n, obs, 3 * j : 3 * j + 3]  # (n_obs, 3), a copy
            if self.kind == "linear" or obs.size < 3:
                # np.interp holds the end values outside the observed range, as documented.
                for c in range(3):
                    out[n, gaps, 3 * j + c] = np.interp(t_all[gaps], t_all[obs], values[:, c])
            else:
                spline = CubicSpline(t_all[obs], values, axis=0)
                inside = (gaps > obs[0]) & (gaps < obs[-1])
                out[n, gaps[inside], 3 * j : 3 * j + 3] = spline(t_all[gaps[inside]])
                out[n, gaps[gaps < obs[0]], 3 * j : 3 * j + 3] = values[0]
                out[n, gaps[gaps > obs[-1]], 3 * j : 3 * j + 3] = values[-1]


_OUTSIDE = 2  # window-pattern code of a frame beyond the sequence (0 = observed, 1 = hidden)


class _WindowFiller(Filler):
    """Fillers over windows t-h..t+h (grouped by pattern); subclasses give `_window_predict`, `_grid`."""

    def __init__(self, half_width: int | None, half_widths: Iterable[int] | None) -> None:
        super().__init__()
        grid = [half_width] if half_width is not None else sorted(set(int(h) for h in (half_widths or HALF_WIDTHS)))
        if not grid or min(grid) < 0:
            raise GraphMoGlowError(f"window half-widths must be >= 0 frames, got {grid}")
        self.half_widths = grid
        self.half_width = 4 if half_width is None else int(half_width)
        self.validation: dict[tuple, float] = {}
        self._poses: list[np.ndarray] | None = None  # training poses; _cache: what they give
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._precision: tuple[list, np.ndarray] | None = None  # set by fill_with_precision

    def fit(self, train: Training, val: np.ndarray | None = None, val_mask: np.ndarray | None = None) -> "Filler":
        """Keep the training poses; `val` (N, T, D), `val_mask` (N, T, M) choose parameters left None."""
        self._poses = [c[:, :-3] for c in _training_sequences(train)]
        self.mean_pose = np.concatenate(self._poses).mean(axis=0)
        self._cache = {}
        if val is not None:
            self.choose(val, val_mask)
        return self

    def window_stats(self, half_width: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of the stacked training poses for windows of 2 * half_width + 1 frames."""
        if self._poses is None:
            raise GraphMoGlowError(f"the {self.name} baseline must be fitted on training data first")
        if ("stats", half_width) not in self._cache:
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

    def fill_with_precision(self, clips: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, FramePrecision]:
        """`fill`, and the precision of each frame's fill (`FramePrecision`)."""
        _, mask_checked, m = _check(clips, mask)
        self._precision = ([], np.full(mask_checked.shape[:2], -1, dtype=np.int64))
        try:
            out = self.fill(clips, mask)
            blocks, group = self._precision
        finally:
            self._precision = None
        return out, FramePrecision(group, np.stack(blocks) if blocks else np.zeros((0, 3 * m, 3 * m)))

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int) -> None:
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
            if self._precision is not None:
                blocks, group = self._precision
                block = np.zeros((p3, p3))
                block[np.ix_(cols, cols)] = self._window_precision(obs, target, pattern[:, 0] != _OUTSIDE)
                group[s, f] = len(blocks)
                blocks.append(block)


class SpatioTemporalGaussianFiller(_WindowFiller):
    """Conditional mean of frame t's hidden coordinates given the observed ones of frames t-h..t+h.

    Arguments:
        half_width: h, frames on each side of t; None = choose on validation (default 4).
        ridge_cm2: added to the observed covariance's diagonal (cm^2, > 0); None = choose (1e-3).
        half_widths, ridges_cm2: the grids searched on validation data.
    """

    name = "st_gaussian"
    has_precision = True

    def __init__(self, half_width: int | None = None, ridge_cm2: float | None = None,
                 half_widths: Iterable[int] | None = None, ridges_cm2: Iterable[float] | None = None) -> None:
        super().__init__(half_width, half_widths)
        grid = [ridge_cm2] if ridge_cm2 is not None else sorted(set(float(r) for r in (ridges_cm2 or RIDGES_CM2)))
        if not grid or min(grid) <= 0:
            raise GraphMoGlowError(f"ridges must be > 0 cm^2, got {grid}")
        self.ridges_cm2 = grid
        self.ridge_cm2 = 1e-3 if ridge_cm2 is None else float(ridge_cm2)

    def _grid(self) -> list[dict]:
        return [{"half_width": h, "ridge_cm2": r} for h in self.half_widths for r in self.ridges_cm2]

    def _window_model(self, exists: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and precision (S + r I)^-1 of the stacked vector over the frames that exist."""
        key = ("precision", self.half_width, self.ridge_cm2, exists.tobytes())
        if key not in self._cache:
            if len(self._cache) > 40:  # bounded memory; an entry is rebuilt in milliseconds
                self._cache = {k: v for k, v in self._cache.items() if k[0] != "precision"}
            mean, cov = self.window_stats(self.half_width)
            e = np.repeat(exists, len(mean) // len(exists))
            prec = np.linalg.inv(cov[np.ix_(e, e)] + self.ridge_cm2 * np.eye(int(e.sum())))
            self._cache[key] = (mean[e], (prec + prec.T) / 2)
        return self._cache[key]

    def _window_predict(self, x_obs: np.ndarray, obs: np.ndarray, target: np.ndarray, exists: np.ndarray) -> np.ndarray:
        mean, prec = self._window_model(exists)
        e = np.repeat(exists, len(obs) // len(exists))
        o, t = obs[e], target[e]
        u = np.flatnonzero(~o)
        x = np.zeros((len(x_obs), len(o)))
        x[:, o] = x_obs - mean[o]
        rows = prec[u]  # P_u. ; P_uo (x_o - mu_o) = P_u. x as x is 0 where unobserved
        z = np.linalg.solve(rows[:, u], rows @ x.T)  # (n_u, F)
        return mean[t] - z[t[u]].T

    def _window_precision(self, obs: np.ndarray, target: np.ndarray, exists: np.ndarray) -> np.ndarray:
        _, prec = self._window_model(exists)
        e = np.repeat(exists, len(obs) // len(exists))
        u = np.flatnonzero(~obs[e])
        pick = target[e][u]
        cov = np.linalg.inv(prec[np.ix_(u, u)])[np.ix_(pick, pick)]  # conditional covariance of the target
        out = np.linalg.inv((cov + cov.T) / 2)
        return (out + out.T) / 2


    def gaussian_field(self, mask: np.ndarray) -> GaussianField:
        """The `GaussianField` of takes (N, T, M) under `mask`: the windows holding a hidden marker."""
        mask = np.asarray(mask, dtype=bool)
        if mask.ndim != 3:
            raise GraphMoGlowError(f"mask must be (N, T, M), got shape {mask.shape}")
        p3 = self._require_fit().shape[0]
        if p3 != 3 * mask.shape[-1]:
            raise GraphMoGlowError(f"fitted on {p3 // 3} joints, the mask has {mask.shape[-1]}")
        h, t_len, n_win = self.half_width, mask.shape[1], 2 * self.half_width + 1
        near = mask.any(axis=-1)
        if h:
            padded = np.pad(near, ((0, 0), (h, h)))
            near = sliding_window_view(padded, n_win, axis=1).any(axis=-1)
        seq, frame = np.nonzero(near)
        # which window frames exist: (frames cut on the left, on the right)
        cut = np.stack([np.maximum(0, h - frame), np.maximum(0, frame + h - t_len + 1)], axis=1)
        cuts, pattern = np.unique(cut, axis=0, return_inverse=True)
        means = np.zeros((len(cuts), n_win * p3))
        precision = np.zeros((len(cuts), n_win * p3, n_win * p3))
        for e, (left, right) in enumerate(cuts):
            exists = np.zeros(n_win, dtype=bool)
            exists[left : n_win - right] = True
            mean, prec = self._window_model(exists)
            rows = np.flatnonzero(np.repeat(exists, p3))
            means[e, rows] = mean
            precision[e][np.ix_(rows, rows)] = prec
        return GaussianField(h, np.stack([seq, frame], axis=1).astype(np.int64), pattern.reshape(-1).astype(np.int64),
                             means, precision)


class JointGaussianFiller(SpatioTemporalGaussianFiller):
    """All of a take's hidden coordinates at once: the mode of `GaussianField`, the product of
    the spatio-temporal Gaussian's window densities over the take (one sparse linear solve per
    take).  Where ``st_gaussian`` predicts each frame from the *observed* coordinates of its
    window only, this lets neighbouring hidden frames inform each other, so the observed
    frames beyond a window still reach into a gap.  `fill_with_joint_precision` gives the field's
    precision of each take's hidden coordinates (`TakePrecision`); `fill_with_precision` each
    frame's marginal of it (from its dense inverse: takes of up to a few thousand hidden
    coordinates).  Arguments as
    `SpatioTemporalGaussianFiller`."""

    name = "joint_gaussian"
    _joint: list | None = None  # set by fill_with_joint_precision

    def __init__(self, half_width: int | None = None, ridge_cm2: float | None = None,
                 half_widths: Iterable[int] | None = None, ridges_cm2: Iterable[float] | None = None) -> None:
        super().__init__(half_width, ridge_cm2, half_widths, ridges_cm2)
        chosen = VALIDATED["joint_gaussian"]  # defaults: the validated ones (a fill costs seconds, not ms)
        self.half_width = chosen["half_width"] if half_width is None else int(half_width)
        self.ridge_cm2 = chosen["ridge_cm2"] if ridge_cm2 is None else float(ridge_cm2)

    def fill_with_joint_precision(self, clips: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, TakePrecision]:
        """`fill`, and the joint precision of each take's fill (`TakePrecision`)."""
        import scipy.sparse

        _, mask_checked, _ = _check(clips, mask)
        self._joint = [scipy.sparse.csr_matrix((0, 0)) for _ in range(len(mask_checked))]
        try:
            out = self.fill(clips, mask)
            joint = TakePrecision(self._joint)
        finally:
            self._joint = None
        return out, joint

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int) -> None:
        import scipy.sparse
        import scipy.sparse.linalg

        if self._require_fit().shape[0] != 3 * m:
            raise GraphMoGlowError(f"fitted on {self.mean_pose.shape[0] // 3} joints, clips have {m}")
        field = self.gaussian_field(mask)
        h, p3, t_len = self.half_width, 3 * m, out.shape[1]
        n_win = 2 * h + 1
        offsets = np.arange(-h, h + 1)
        for i in np.unique(field.frames[:, 0]):
            hid = np.repeat(mask[i], 3, axis=-1)  # (T, 3M)
            index = np.full((t_len, p3), -1)
            index[hid] = np.arange(int(hid.sum()))
            pose = out[i, :, :p3]
            rows, cols, vals = [], [], []
            rhs = np.zeros(int(hid.sum()))
            for (_, t), e in zip(field.frames[field.frames[:, 0] == i], field.pattern[field.frames[:, 0] == i]):
                at = t + offsets
                inside = (at >= 0) & (at < t_len)
                x = np.zeros((n_win, p3))
                x[inside] = pose[at[inside]]
                gi = np.full((n_win, p3), -1)
                gi[inside] = index[at[inside]]
                gi, x = gi.ravel(), x.ravel()
                u = np.flatnonzero(gi >= 0)
                o = np.flatnonzero((gi < 0) & np.repeat(inside, p3))
                prec, mean = field.precision[e], field.mean[e]
                p_uu = prec[np.ix_(u, u)]
                rhs[gi[u]] += p_uu @ mean[u] - prec[np.ix_(u, o)] @ (x[o] - mean[o])
                rows.append(np.repeat(gi[u], len(u)))
                cols.append(np.tile(gi[u], len(u)))
                vals.append(p_uu.ravel())
            q = scipy.sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                        shape=(len(rhs), len(rhs))).tocsc()
            pose[hid] = scipy.sparse.linalg.spsolve(q, rhs) if len(rhs) > 1 else rhs / q.toarray().ravel()
            if self._joint is not None:  # the field's precision is q / L
                self._joint[i] = (q / n_win).tocsr()
            if self._precision is not None:  # per frame, the field's marginal
                cov = np.linalg.inv(q.toarray()) * n_win
                blocks, group = self._precision
                for t in np.flatnonzero(hid.any(axis=1)):
                    cols_t = np.flatnonzero(hid[t])
                    at_t = index[t, cols_t]
                    block = np.zeros((p3, p3))
                    inv = np.linalg.inv(cov[np.ix_(at_t, at_t)])
                    block[np.ix_(cols_t, cols_t)] = (inv + inv.T) / 2
                    group[i, t] = len(blocks)
                    blocks.append(block)


class TimeDelayPCAFiller(_WindowFiller):
    """Least-squares fit of the first k principal components of windows t-h..t+h to what is observed.

    Arguments:
        half_width: h; None = choose on validation (default 4).
        k: number of components; None = choose on validation (default: the smallest k
            explaining 99.9 % of the training variance of the stacked vectors).
        half_widths, ks: the grids searched on validation data.
    """

    name = "td_pca"

    def __init__(self, half_width: int | None = None, k: int | None = None,
                 half_widths: Iterable[int] | None = None, ks: Iterable[int] | None = None) -> None:
        super().__init__(half_width, half_widths)
        grid = [k] if k is not None else sorted(set(int(v) for v in (ks or TD_PCA_KS)))
        if not grid or min(grid) < 1:
            raise GraphMoGlowError(f"numbers of components must be >= 1, got {grid}")
        self.ks, self.k = grid, k

    def _grid(self) -> list[dict]:
        dim = len(self._require_fit())  # no more components than stacked coordinates
        return [{"half_width": h, "k": k} for h in self.half_widths for k in sorted({min(k, (2 * h + 1) * dim) for k in self.ks})]

    def _basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Principal directions (L·3M, L·3M), by decreasing variance, and the explained fractions."""
        key = ("basis", self.half_width)
        if key not in self._cache:
            evals, evecs = np.linalg.eigh(self.window_stats(self.half_width)[1])
            evals = np.clip(evals[::-1], 0.0, None)
            self._cache[key] = (np.asfortranarray(evecs[:, ::-1]), np.cumsum(evals) / evals.sum())
        return self._cache[key]

    def _window_predict(self, x_obs: np.ndarray, obs: np.ndarray, target: np.ndarray, exists: np.ndarray) -> np.ndarray:
        mean = self.window_stats(self.half_width)[0]
        basis, explained = self._basis()
        k = self.k if self.k is not None else int(np.searchsorted(explained, 0.999) + 1)
        v = basis[:, : min(k, int(obs.sum()))]  # no more components than equations
        if v.shape[1] == 0:
            return np.broadcast_to(mean[target], (len(x_obs), int(target.sum())))
        x = np.zeros((len(x_obs), len(obs)))
        x[:, obs] = x_obs - mean[obs]
        gram = np.eye(v.shape[1]) - v[~obs].T @ v[~obs]  # = v_o^T v_o: v has orthonormal columns
        try:  # gram's eigenvalues lie in [0, 1]; near 0, components are barely observed
            chol = scipy.linalg.cho_factor(gram, check_finite=False)
            well_posed = np.diag(chol[0]).min() ** 2 > 1e-10
        except np.linalg.LinAlgError:
            well_posed = False
        if well_posed:
            coef = scipy.linalg.cho_solve(chol, (x @ v).T, check_finite=False)
        else:  # the minimum-norm fit
            coef = np.linalg.lstsq(v[obs], x[:, obs].T, rcond=1e-5)[0]
        return mean[target] + (v[target] @ coef).T


class ConditionalGaussianFiller(SpatioTemporalGaussianFiller):
    """The per-frame conditional Gaussian: `st_gaussian` with half-width 0 and a relative ridge.

    Arguments:
        ridge: added to the observed covariance's diagonal, as a fraction of the mean training
            variance (> 0; fixed, nothing is chosen on validation).
    """

    name = "gaussian"

    def __init__(self, ridge: float = 1e-6) -> None:
        super().__init__(half_width=0, ridge_cm2=1.0)
        if ridge <= 0:
            raise GraphMoGlowError(f"the ridge must be > 0, got {ridge}")
        self.ridge = ridge

    def fit(self, train: Training, val: np.ndarray | None = None, val_mask: np.ndarray | None = None) -> "Filler":
        super().fit(train)
        self.ridge_cm2 = self.ridge * float(np.trace(self.window_stats(0)[1])) / len(self.mean_pose)
        self.ridges_cm2 = [self.ridge_cm2]
        return self


class PCAFiller(TimeDelayPCAFiller):
    """Per-frame PCA: `td_pca` with half-width 0.

    Arguments:
        k: number of components; None = choose on validation (or by explained variance).
        ks: the grid searched on validation data (capped at 3M).
    """

    name = "pca"

    def __init__(self, k: int | None = None, ks: Iterable[int] | None = None) -> None:
        super().__init__(half_width=0, k=k, ks=ks or PCA_KS)


def make_filler(name: str, **kwargs) -> Filler:
    """A baseline by name (`BASELINES`); keyword arguments go to its constructor."""
    if name in ("linear", "cubic"):
        return InterpolationFiller(name)
    classes = {"mean": MeanPoseFiller, "pca": PCAFiller, "gaussian": ConditionalGaussianFiller,
               "st_gaussian": SpatioTemporalGaussianFiller, "joint_gaussian": JointGaussianFiller,
               "td_pca": TimeDelayPCAFiller}
    if name not in classes:
        raise GraphMoGlowError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
    return classes[name](**kwargs)
