"""Bone fitting of a fill: hidden joints moved, least, so that every bone has the take's own length.

A fill that is right on average can still stretch a bone by a few millimetres frame to frame; a
performer's bones do not change.  `fit_bones` takes the take's bone lengths where both ends are
observed (`bone_rule.seed_bone_lengths`: the median over the take) and, for `iterations` rounds,
sets each bone with a hidden end to that length along its current direction: a hidden child
moves, a hidden parent of an observed child moves, two hidden ends share the change.  Observed
values and the controls are never touched.  A bone never observed in the take keeps the fill's
own median length.  Used by the ``gap`` procedure (`gapfill`), where the validation chose it.
"""

from __future__ import annotations

import numpy as np

from ..bone_rule import seed_bone_lengths
from ..skeleton import Skeleton


def fit_bones(clips: np.ndarray, hidden: np.ndarray, skeleton: Skeleton, iterations: int = 10) -> np.ndarray:
    """A copy of `clips` (N, T, D) cm with the hidden joints (`hidden` (N, T, M)) moved so that
    every bone with a hidden end has the take's length (see the module docstring)."""
    out = np.array(clips, dtype=np.float64, copy=True)
    m = skeleton.n_joints
    pose = out[..., : 3 * m].reshape(*out.shape[:2], m, 3)
    own = seed_bone_lengths(out, np.zeros_like(hidden), skeleton)  # the fill's own lengths: the fallback
    target = seed_bone_lengths(out, hidden, skeleton)
    target = np.where(np.isnan(target), own, target)  # (N, bones)
    bones = skeleton.bones
    for _ in range(iterations):
        for b, (p, c) in enumerate(bones):
            hp, hc = hidden[:, :, p], hidden[:, :, c]
            act = hp | hc
            if not act.any():
                continue
            d = pose[:, :, c] - pose[:, :, p]
            length = np.linalg.norm(d, axis=-1, keepdims=True)
            unit = d / np.maximum(length, 1e-9)
            excess = length - target[:, b][:, None, None]  # (N, T, 1): how much too long
            share_c = np.where(hc & hp, 0.5, np.where(hc, 1.0, 0.0))[..., None]
            share_p = np.where(hc & hp, 0.5, np.where(hp, 1.0, 0.0))[..., None]
            pose[:, :, c] -= share_c * excess * unit
            pose[:, :, p] += share_p * excess * unit
    out[..., : 3 * m] = pose.reshape(*out.shape[:2], 3 * m)
    keep = ~np.repeat(hidden, 3, axis=-1)
    out[..., : 3 * m][keep] = np.asarray(clips, dtype=np.float64)[..., : 3 * m][keep]
    return out.astype(np.asarray(clips).dtype, copy=False)
