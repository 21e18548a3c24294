"""Non-learned baselines for filling hidden markers (numpy/scipy only).

The reconstruction tables compare the flows against these; `graphmoglow.evaluate` and the
report run them on the same masks.  Every filler has the same interface::

    filler = make_filler("gaussian").fit(train_frames)        # (..., D) training poses
    filled = filler.fill(clips, mask)                        # (N, T, D), mask (N, T, M) True = hidden

Only the pose channels of hidden (frame, joint) entries change; every observed value (and every
control channel) comes back bit-identical.  Hidden entries of the input may hold anything,
NaN included: they are never read.  Everything works in the root-local frame (the pose channels
as they are), in cm.

* ``mean``: the training mean pose (the floor any method must beat).
* ``linear`` / ``cubic``: interpolation over time, per sequence, joint and coordinate, between
  the frames where that joint is observed (``cubic``: scipy's not-a-knot cubic spline).  Gaps at
  the ends of a sequence have observations on one side only: we *hold the nearest observed
  value*.  A joint hidden in every frame of a sequence gets the training mean pose if the
  filler was fitted, else an error.
* ``pca``: gap filling from inter-marker correlations after Gloersen & Federolf (2016): the
  principal components of the training poses; for each frame, the coefficients of the first k
  components are fitted by least squares to the observed coordinates (minus the mean) and the
  hidden coordinates are read off the reconstruction.  k is chosen on validation data (lowest
  hidden-marker error over a grid) when given, else the smallest k explaining 99.9 % of the
  training variance.  (Their method also normalises and iterates on the gappy recording
  itself; fitting on separate clean training poses is the variant the issue asks for.)
* ``gaussian``: the conditional Gaussian, i.e. the best linear predictor from the training mean
  and covariance: ``x_h = mu_h + S_ho S_oo^-1 (x_o - mu_o)``, with a small ridge (1e-6 of the
  mean variance) because some root-local coordinates are (near) constant.

The per-frame methods group frames by their pattern of hidden joints, so the cost is one small
solve per distinct pattern, not per frame.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np
from scipy.interpolate import CubicSpline

from .errors import GraphMoGlowError

BASELINES = ("mean", "linear", "cubic", "pca", "gaussian")


def _check(clips: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Validate (N, T, D) clips against an (N, T, M) hidden mask; returns float64 copies and M."""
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


def _training_poses(train: np.ndarray) -> np.ndarray:
    """(..., D) training features -> (F, 3M) float64 poses, checked."""
    train = np.asarray(train, dtype=np.float64)
    if train.ndim < 2 or (train.shape[-1] - 3) % 3:
        raise GraphMoGlowError(f"training data must be (..., 3M + 3), got shape {train.shape}")
    poses = train.reshape(-1, train.shape[-1])[:, :-3]
    if not np.isfinite(poses).all():
        raise GraphMoGlowError("training data hold NaN or infinite values")
    if len(poses) < 2:
        raise GraphMoGlowError("training data need at least two frames")
    return poses


class Filler:
    """Base class: `fit` on training features, then `fill` hidden markers.

    Subclasses set `name` (one of `BASELINES`) and implement `_fill_pose`.
    """

    name = "base"

    def __init__(self) -> None:
        self.mean_pose: np.ndarray | None = None

    def fit(self, train: np.ndarray, val: np.ndarray | None = None, val_mask: np.ndarray | None = None) -> "Filler":
        """Learn from training features (..., D); `val`/`val_mask` tune a parameter where there is one."""
        self.mean_pose = _training_poses(train).mean(axis=0)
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

    def _require_fit(self) -> np.ndarray:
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
                    raise GraphMoGlowError(
                        f"sequence {n}: joint {j} is hidden in every frame; interpolation needs "
                        "observations (fit the filler on training data to fall back to the mean pose)"
                    )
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


class _PatternFiller(Filler):
    """Per-frame fillers: frames grouped by hidden-joint pattern, one linear map per pattern."""

    def _predict(self, x_obs: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Hidden coordinates (F, n_hidden) from observed ones (F, n_obs); `obs` a (3M,) bool."""
        raise NotImplementedError

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int) -> None:
        mean = self._require_fit()
        if mean.shape[0] != 3 * m:
            raise GraphMoGlowError(f"fitted on {mean.shape[0] // 3} joints, clips have {m}")
        flat = out.reshape(-1, out.shape[-1])  # a view: out is C-contiguous
        cols = np.arange(3 * m)
        fmask = mask.reshape(-1, m)
        rows = np.flatnonzero(fmask.any(axis=1))
        patterns, inverse = np.unique(fmask[rows], axis=0, return_inverse=True)
        for p, pattern in enumerate(patterns):
            sel = rows[inverse.ravel() == p]
            obs = np.repeat(~pattern, 3)
            flat[np.ix_(sel, cols[~obs])] = self._predict(flat[np.ix_(sel, cols[obs])], obs)


class ConditionalGaussianFiller(_PatternFiller):
    """Best linear predictor of the hidden coordinates from the training mean and covariance.

    Arguments:
        ridge: added to the covariance's diagonal, as a fraction of the mean variance.
    """

    name = "gaussian"

    def __init__(self, ridge: float = 1e-6) -> None:
        super().__init__()
        self.ridge = ridge
        self.cov: np.ndarray | None = None

    def fit(self, train: np.ndarray, val: np.ndarray | None = None, val_mask: np.ndarray | None = None) -> "Filler":
        poses = _training_poses(train)
        self.mean_pose = poses.mean(axis=0)
        cov = np.cov(poses, rowvar=False)
        self.cov = cov + self.ridge * np.trace(cov) / cov.shape[0] * np.eye(cov.shape[0])
        return self

    def _predict(self, x_obs: np.ndarray, obs: np.ndarray) -> np.ndarray:
        s_oo = self.cov[np.ix_(obs, obs)]
        s_ho = self.cov[np.ix_(~obs, obs)]
        coef = np.linalg.solve(s_oo, (x_obs - self.mean_pose[obs]).T)  # (n_obs, F)
        return self.mean_pose[~obs] + (s_ho @ coef).T


class PCAFiller(_PatternFiller):
    """Least-squares fit of the first k principal components to the observed coordinates.

    Arguments:
        k: number of components; None = choose on validation (or by explained variance).
        ks: the grid searched on validation data.
    """

    name = "pca"

    def __init__(self, k: int | None = None, ks: Iterable[int] | None = None) -> None:
        super().__init__()
        self.k = k
        self.ks = None if ks is None else sorted(set(int(v) for v in ks))
        self.components: np.ndarray | None = None
        self.validation: dict[int, float] = {}

    def fit(self, train: np.ndarray, val: np.ndarray | None = None, val_mask: np.ndarray | None = None) -> "Filler":
        poses = _training_poses(train)
        self.mean_pose = poses.mean(axis=0)
        _, s, vt = np.linalg.svd(poses - self.mean_pose, full_matrices=False)
        self.components = vt.T  # (3M, r), columns by decreasing variance
        if self.k is not None:
            return self
        if val is None:
            explained = np.cumsum(s**2) / np.sum(s**2)
            self.k = int(np.searchsorted(explained, 0.999) + 1)
            return self
        if val_mask is None:
            raise GraphMoGlowError("choosing k on validation data needs a validation mask")
        val = np.asarray(val, dtype=np.float64)
        val_mask = np.asarray(val_mask, dtype=bool)
        r = self.components.shape[1]
        grid = self.ks or sorted({1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, r} & set(range(1, r + 1)))
        truth = val[..., :-3].reshape(*val.shape[:2], -1, 3)
        for k in grid:
            self.k = k
            pred = self.fill(val, val_mask)[..., :-3].reshape(truth.shape)
            self.validation[k] = float(np.linalg.norm(pred - truth, axis=-1)[val_mask].mean())
        self.k = min(self.validation, key=self.validation.get)
        return self

    def _predict(self, x_obs: np.ndarray, obs: np.ndarray) -> np.ndarray:
        k = min(self.k, int(obs.sum()))  # no more components than equations
        v = self.components[:, :k]
        coef, *_ = np.linalg.lstsq(v[obs], (x_obs - self.mean_pose[obs]).T, rcond=None)
        return self.mean_pose[~obs] + (v[~obs] @ coef).T


def make_filler(name: str, **kwargs) -> Filler:
    """A baseline by name (`BASELINES`); keyword arguments go to its constructor."""
    if name == "mean":
        return MeanPoseFiller()
    if name in ("linear", "cubic"):
        return InterpolationFiller(name)
    if name == "pca":
        return PCAFiller(**kwargs)
    if name == "gaussian":
        return ConditionalGaussianFiller(**kwargs)
    raise GraphMoGlowError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
