"""Seed windows for generation, cut from a split's full clips (`cut_seeds`, a `SeedSet`).

Where it sits: between the prepared clips (`graphmoglow.data`) and generation:
`sampling.generate_file` and `pipeline` cut the H-frame histories that `sampling.generate`
continues (H + frames when the data's own controls and ground truth come along), each with
its clip, start frame and world origin, and a report of what was used, skipped and reused
that goes into the sequence file's header.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import GraphMoGlowError
from .features import integrate_root


@dataclass
class SeedSet:
    """Seed windows cut from a split's full clips.

    Arguments:
        windows: (S, L, D) float32 frames from the window's start (L = H, or H + frames
            when the data's control and ground truth are used).
        origin: (S, 3) world root (x, z, theta) at each window's first frame.
        clip: (S,) int64 index of the clip each window comes from; start: (S,) first frame.
        names: clip name per window.
        report: counts of what was used, skipped and reused (goes into the header).
    """

    windows: np.ndarray
    origin: np.ndarray
    clip: np.ndarray
    start: np.ndarray
    names: list[str]
    report: dict

    def spread(self, n: int) -> "SeedSet":
        """`n` seeds evenly spaced over these (all of them if there are fewer): a small sample
        that spans every clip instead of the first clips in name order."""
        if n >= len(self.windows):
            return self
        idx = np.linspace(0, len(self.windows) - 1, n).round().astype(np.int64)
        return SeedSet(self.windows[idx], self.origin[idx], self.clip[idx], self.start[idx],
                       [self.names[i] for i in idx], {**self.report, "seeds": n, "spread_from": len(self.windows)})

    @property
    def window_index(self) -> np.ndarray:
        """(S,) int64: the distinct window each seed is, numbered in (clip, start) order;
        seeds that reuse a window (more asked for than the data has) share its number.
        This is the ``seed_index`` of the sequence files written from these seeds."""
        _, inverse = np.unique(np.stack([self.clip, self.start], axis=1), axis=0, return_inverse=True)
        return inverse.reshape(-1).astype(np.int64)


def cut_seeds(
    clips: list[np.ndarray],
    length: int,
    n_seeds: int | None,
    origins: np.ndarray | None = None,
    names: list[str] | None = None,
    source: str = "",
    stride: int | None = None,
) -> SeedSet:
    """Windows of `length` frames starting every `stride` frames (default `length`: no
    overlap): the first window of every long-enough clip, then every clip's second window,
    and so on, until `n_seeds` (all windows if None).

    Clips shorter than `length` are skipped (counted in the report).  If more seeds are
    asked for than there are windows, windows are reused in the same order (their samples
    still differ: every row draws its own latents); the report says how many.
    """
    order: list[tuple[int, int]] = []
    stride = length if stride is None else int(stride)
    per_clip = [(len(c) - length) // stride + 1 if len(c) >= length else 0 for c in clips]
    for k in range(max(per_clip, default=0)):
        order.extend((i, k * stride) for i, n in enumerate(per_clip) if n > k)
    skipped = sum(1 for n in per_clip if n == 0)
    if not order:
        longest = max((len(c) for c in clips), default=0)
        raise GraphMoGlowError(
            f"{source}: no clip has the {length} frames needed (longest has {longest}); "
            "ask for fewer --frames or use a synthetic --control"
        )
    want = len(order) if n_seeds is None else int(n_seeds)
    reused = max(0, want - len(order))
    picked = [order[i % len(order)] for i in range(want)]
    windows = np.stack([clips[i][s : s + length] for i, s in picked]).astype(np.float32)
    origin = np.zeros((want, 3))
    for row, (i, s) in enumerate(picked):
        o = np.zeros(3) if origins is None else np.asarray(origins[i], dtype=np.float64)
        if s:
            pos, theta = integrate_root(clips[i][: s + 1, -3:].astype(np.float64), o)
            origin[row] = [pos[s, 0], pos[s, 1], theta[s]]
        else:
            origin[row] = o
    report = {
        "clips": len(clips),
        "clips_too_short": skipped,
        "windows_available": len(order),
        "seeds": want,
        "seeds_reused": reused,
        "window_frames": length,
    }
    return SeedSet(
        windows,
        origin,
        np.array([i for i, _ in picked], dtype=np.int64),
        np.array([s for _, s in picked], dtype=np.int64),
        [(names[i] if names is not None else str(i)) for i, _ in picked],
        report,
    )
