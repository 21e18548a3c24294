"""``joint_gaussian``: every hidden coordinate of a take at once, the mode of `GaussianField`
(the product of the spatio-temporal Gaussian's window densities over the take), one sparse
solve per take, and its precision of all of them (`TakePrecision`) or of each frame.

Where it sits: a `gaussians.SpatioTemporalGaussianFiller`; `map`'s default start and the
precision of its "joint" anchor (`reconstruction.chosen`: its window and ridge).
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

from ...errors import GraphMoGlowError
from ..chosen import BASELINE_PARAMS
from .gaussians import SpatioTemporalGaussianFiller
from .precision import TakePrecision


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
    has_take_precision = True

    def __init__(self, half_width: int | None = None, ridge_cm2: float | None = None,
                 half_widths: Iterable[int] | None = None, ridges_cm2: Iterable[float] | None = None,
                 controls: bool | None = None) -> None:
        chosen = BASELINE_PARAMS["joint_gaussian"]  # defaults: the validated ones (a fill costs seconds, not ms)
        super().__init__(half_width, ridge_cm2, half_widths, ridges_cm2,
                         bool(chosen.get("controls", False)) if controls is None else controls)
        self.half_width = chosen["half_width"] if half_width is None else int(half_width)
        self.ridge_cm2 = chosen["ridge_cm2"] if ridge_cm2 is None else float(ridge_cm2)

    def fill_with_joint_precision(self, clips: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, TakePrecision]:
        """`fill`, and the joint precision of each take's fill (`TakePrecision`)."""
        return self.fill_as(clips, mask, "take")

    def _fill_frames(self, out: np.ndarray, mask: np.ndarray, m: int, collect: Any = None) -> None:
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
            if isinstance(collect, list):  # the take's precision: the field's is q / L
                collect[i] = (q / n_win).tocsr()
            elif collect is not None:  # per frame, the field's marginal
                cov = np.linalg.inv(q.toarray()) * n_win
                for t in np.flatnonzero(hid.any(axis=1)):
                    cols_t = np.flatnonzero(hid[t])
                    at_t = index[t, cols_t]
                    block = np.zeros((p3, p3))
                    inv = np.linalg.inv(cov[np.ix_(at_t, at_t)])
                    block[np.ix_(cols_t, cols_t)] = (inv + inv.T) / 2
                    collect.add(i, t, block)

    def dense_field(self, t_len: int) -> tuple[np.ndarray, np.ndarray]:
        """(Q (P, P), eta (P,)), P = t_len * 3M: `GaussianField`'s energy of a whole take of
        `t_len` frames as ``1/2 x^T Q x - eta^T x + const`` over its pose coordinates (frame, then
        coordinate).  It does not depend on the mask, so takes of one length share it (cached):
        `fill_dense` fills them with one small dense solve each."""
        if self.control_scale is not None:
            raise GraphMoGlowError("the dense field is of pose coordinates only: fit the joint Gaussian without controls")
        cache = self.__dict__.setdefault("_dense", {})
        if t_len not in cache:
            p3 = self._require_fit().shape[0]
            field = self.gaussian_field(np.ones((1, t_len, p3 // 3), dtype=bool))
            h, n_win = self.half_width, 2 * self.half_width + 1
            q = np.zeros(((t_len + 2 * h) * p3,) * 2)
            eta = np.zeros((t_len + 2 * h) * p3)
            for (_, t), e in zip(field.frames, field.pattern):  # window of centre t covers padded rows t..t+2h
                sl = slice(t * p3, (t + n_win) * p3)
                prec = field.precision[e]
                q[sl, sl] += prec
                eta[sl] += prec @ field.mean[e]
            inner = slice(h * p3, (h + t_len) * p3)
            cache[t_len] = (q[inner, inner] / n_win, eta[inner] / n_win)
        return cache[t_len]

    def fill_dense(self, clips: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """`fill` of takes (N, T, D) by dense solves against `dense_field(T)`: the same mode (to
        rounding), milliseconds per take of a few hundred hidden coordinates, for short takes
        (T * 3M up to a few thousand; the GapFlow's training windows and its joint-Gaussian base).
        A joint Gaussian with the controls has no dense field of its own: it fills by `fill`."""
        if self.control_scale is not None:
            return self.fill(clips, mask)
        clips = np.asarray(clips)
        mask = np.asarray(mask, dtype=bool)
        n, t_len, _ = clips.shape
        p3 = self._require_fit().shape[0]
        q, eta = self.dense_field(t_len)
        out = np.array(clips, dtype=np.float64, copy=True)
        hidden = np.repeat(mask, 3, axis=-1).reshape(n, -1)
        flat = np.where(hidden, 0.0, np.nan_to_num(out[..., :p3]).reshape(n, -1))
        q_obs = flat @ q  # (N, P): Q x with the hidden entries at 0, every take in one product (Q symmetric)
        for i in range(n):
            hid = hidden[i]
            if hid.any():
                flat[i, hid] = np.linalg.solve(q[np.ix_(hid, hid)], eta[hid] - q_obs[i, hid])
        out[..., :p3] = flat.reshape(n, t_len, p3)
        return out.astype(clips.dtype, copy=False)

