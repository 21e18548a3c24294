"""The conditional Gaussians: per frame (``gaussian``) and spatio-temporal (``st_gaussian``:
frame t's hidden coordinates given every observed coordinate of frames t-h..t+h), with the
precision of each frame's fill and the window densities of a whole take (`GaussianField`).

Where it sits: `window._WindowFiller` subclasses; `joint_gaussian` builds on
`SpatioTemporalGaussianFiller`.  A fitted one is a dict of arrays (`to_arrays` /
`load_arrays`), so its statistics can travel without the training data.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ...errors import GraphMoGlowError
from .base import Filler, Training
from .precision import GaussianField
from .window import _WindowFiller

#: Ridges (cm^2) searched on validation data when a parameter is left as None.
RIDGES_CM2 = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)


class SpatioTemporalGaussianFiller(_WindowFiller):
    """Conditional mean of frame t's hidden coordinates given the observed ones of frames t-h..t+h.

    Arguments:
        half_width: h, frames on each side of t; None = choose on validation (default 4).
        ridge_cm2: added to the observed covariance's diagonal (cm^2, > 0); None = choose (1e-3).
        half_widths, ridges_cm2: the grids searched on validation data.
        controls: condition on the root's controls too (three more always-observed coordinates
            per frame, `window._WindowFiller`).
    """

    name = "st_gaussian"
    has_precision = True

    def __init__(self, half_width: int | None = None, ridge_cm2: float | None = None,
                 half_widths: Iterable[int] | None = None, ridges_cm2: Iterable[float] | None = None,
                 controls: bool = False) -> None:
        super().__init__(half_width, half_widths)
        self.controls = bool(controls)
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

    def to_arrays(self, compact: bool = False) -> dict[str, np.ndarray]:
        """The fitted state as a dict of arrays (what a checkpoint can hold): the training mean
        pose, the window parameters and the window statistics at them.  `compact`: the
        symmetric window covariance as its upper triangle in float32 (5 MB at h = 12, 13 MB at
        h = 20, half of float64's full matrix; the fills are unchanged to 1e-4 cm on validation at
        h = 12, to 2e-3 cm at h = 20).  Its block-
        Toeplitz form (one lag covariance per offset, 0.4 MB) is not enough: it is not positive
        semi-definite (eigenvalues down to -32 cm^2 against the 1e-4 ridge) and fills 3-19x worse."""
        mean, cov = self.window_stats(self.half_width)
        out = {"mean_pose": self._require_fit(), "half_width": np.asarray(self.half_width),
               "ridge_cm2": np.asarray(self.ridge_cm2)}
        if self.control_scale is not None:
            out["control_scale"] = self.control_scale
        if compact:
            upper = cov[np.triu_indices(len(cov))].astype(np.float32)
            return {**out, "window_mean": mean.astype(np.float32), "window_cov_upper": upper}
        return {**out, "window_mean": mean, "window_cov": cov}

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> "SpatioTemporalGaussianFiller":
        """Restore `to_arrays`' state (either form): this filler then fills as the one that was fitted."""
        self.mean_pose = np.asarray(arrays["mean_pose"], dtype=np.float64)
        self.half_width, self.ridge_cm2 = int(arrays["half_width"]), float(arrays["ridge_cm2"])
        self.half_widths, self.ridges_cm2 = [self.half_width], [self.ridge_cm2]
        self._poses = None
        scale = arrays.get("control_scale")
        self.control_scale = None if scale is None else np.asarray(scale, dtype=np.float64).reshape(3)
        self.controls = self.control_scale is not None
        mean = np.asarray(arrays["window_mean"], dtype=np.float64)
        if "window_cov_upper" in arrays:
            n = len(mean)
            upper = np.asarray(arrays["window_cov_upper"], dtype=np.float64)
            if upper.shape != (n * (n + 1) // 2,):
                raise GraphMoGlowError(f"a window covariance of {n} coordinates needs {n * (n + 1) // 2} "
                                       f"upper-triangle entries, got {upper.shape}")
            cov = np.zeros((n, n))
            cov[np.triu_indices(n)] = upper
            cov = cov + np.triu(cov, 1).T
        else:
            cov = np.asarray(arrays["window_cov"], dtype=np.float64)
        if cov.shape != (len(mean), len(mean)) or len(mean) != (2 * self.half_width + 1) * len(self.mean_pose):
            raise GraphMoGlowError(f"window statistics of shape {mean.shape}, {cov.shape} do not fit half-width "
                                   f"{self.half_width} and {len(self.mean_pose)} pose coordinates")
        self._cache = {("stats", self.half_width): (mean, cov)}
        return self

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
