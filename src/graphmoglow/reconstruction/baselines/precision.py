"""How sure a Gaussian filler is of its fill: the precision types `map`'s anchors read.

Where it sits: `Filler.fill_as` returns them with a fill (``st_gaussian`` / ``joint_gaussian``);
`reconstruction.map` reads `FramePrecision` (the "gaussian" anchor) and `TakePrecision` (the
"joint" anchor); `GaussianField` is the joint Gaussian's density of a whole take.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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

    def takes(self, rows: np.ndarray) -> "FramePrecision":
        """The precision of the takes `rows` (an index array; every block is kept)."""
        return FramePrecision(self.group[rows], self.blocks)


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

    def takes(self, rows: np.ndarray) -> "TakePrecision":
        """The precision of the takes `rows` (an index array)."""
        return TakePrecision([self.matrices[i] for i in rows])

    def restrict(self, mask: np.ndarray, keep: np.ndarray) -> "TakePrecision":
        """The precision of the entries of `keep` given the others of `mask` (both (N, T, M)),
        i.e. the sub-matrices on `keep`."""
        out = []
        for q, hid, k in zip(self.matrices, mask, keep):
            pick = np.flatnonzero(np.repeat(k, 3, axis=-1)[np.repeat(hid, 3, axis=-1)])
            out.append(q[pick][:, pick].tocsr())
        return TakePrecision(out)


@dataclass
class FrameBlocks:
    """A `FramePrecision` being built by a fill: `add` one block for the frames it covers."""

    n: int
    t: int
    group: np.ndarray = field(init=False)
    blocks: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.group = np.full((self.n, self.t), -1, dtype=np.int64)

    def add(self, seqs: np.ndarray, frames: np.ndarray, block: np.ndarray) -> None:
        """Frames (seqs, frames) share `block` (3M, 3M)."""
        self.group[seqs, frames] = len(self.blocks)
        self.blocks.append(block)

    def build(self, m: int) -> FramePrecision:
        return FramePrecision(self.group, np.stack(self.blocks) if self.blocks else np.zeros((0, 3 * m, 3 * m)))
