"""Bone-length analysis (the paper's bl_rmse and bl_sigma) on feature clips.

Part of `graphmoglow.metrics`; used by `graphmoglow.evaluate`.

Definitions (cm):

* Bone length: for every parent-child pair of ``skeleton.bones`` and every frame, the Euclidean
  distance between the two joints' positions.  Positions are taken straight from the pose
  channels (root-local frame): distances do not change under the per-frame rigid motion to
  world space, so no integration is needed.
* Reference lengths: the ground-truth skeleton's length of each bone, taken as the mean over
  every frame of the reference clips (capture gives constant lengths up to resampling noise).
* ``rmse_cm`` (bl_rmse): square root of the mean squared difference between generated lengths
  and the reference length of the same bone, over all bones, frames and sequences.
* ``std_cm`` (bl_sigma): for each bone of each sequence, the standard deviation of its length
  over time; averaged over bones and sequences.  The paper prints its unit as cm^2, which
  suggests a variance; we report the standard deviation in cm and, for comparison,
  ``var_cm2``, the same average of variances.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import GraphMoGlowError
from ..features import split
from ..skeleton import Skeleton
from .footsteps import _as_sequences


def bone_lengths(clip: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Lengths (T, B) in cm of every bone of one feature clip (T, D), in `skeleton.bones` order."""
    pose, _ = split(np.asarray(clip, dtype=np.float64))
    if pose.shape[-2] != skeleton.n_joints:
        raise GraphMoGlowError(
            f"clips have {pose.shape[-2]} joints but skeleton {skeleton.name} has {skeleton.n_joints}"
        )
    parent, child = np.array(skeleton.bones).T
    return np.linalg.norm(pose[:, child] - pose[:, parent], axis=-1)


def reference_lengths(clips: np.ndarray | Sequence[np.ndarray], skeleton: Skeleton) -> np.ndarray:
    """Per-bone mean length (B,) in cm over every frame of the reference clips."""
    lengths = np.concatenate([bone_lengths(c, skeleton) for c in _as_sequences(clips)], axis=0)
    return lengths.mean(axis=0)


def bone_analysis(
    clips: np.ndarray | Sequence[np.ndarray],
    skeleton: Skeleton,
    reference: np.ndarray | Sequence[np.ndarray] | None = None,
    reference_length_cm: np.ndarray | None = None,
) -> dict:
    """bl_rmse and bl_sigma of `clips` against the reference skeleton's bone lengths.

    Arguments:
        clips: (N, T, D) features or a list of (T_i, D) clips to evaluate.
        skeleton: gives the bones.
        reference: ground-truth clips whose per-bone mean length is the target; or
        reference_length_cm: the target lengths (B,) directly.

    Returns ``{"rmse_cm", "std_cm", "var_cm2", "max_abs_error_cm", "per_bone_rmse_cm"}``,
    per-bone entries keyed by the child joint's name.
    """
    if reference_length_cm is None:
        if reference is None:
            raise GraphMoGlowError("bone analysis needs reference clips or reference lengths")
        reference_length_cm = reference_lengths(reference, skeleton)
    target = np.asarray(reference_length_cm, dtype=np.float64)
    if target.shape != (len(skeleton.bones),):
        raise GraphMoGlowError(f"expected {len(skeleton.bones)} reference bone lengths, got {target.shape}")
    per_seq = [bone_lengths(c, skeleton) for c in _as_sequences(clips)]
    if not per_seq:
        raise GraphMoGlowError("bone analysis needs at least one sequence")
    err = np.concatenate([l - target for l in per_seq], axis=0)  # (sum T, B)
    std = np.stack([l.std(axis=0) for l in per_seq])  # (N, B)
    return {
        "rmse_cm": float(np.sqrt(np.mean(err**2))),
        "std_cm": float(std.mean()),
        "var_cm2": float((std**2).mean()),
        "max_abs_error_cm": float(np.abs(err).max()),
        "per_bone_rmse_cm": {
            skeleton.names[c]: float(v) for (_, c), v in zip(skeleton.bones, np.sqrt(np.mean(err**2, axis=0)))
        },
    }
