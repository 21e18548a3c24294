"""Rotations and kinematics of a joint hierarchy: axis rotations, forward kinematics, slerp
and rotation-aware resampling of local transforms.

Where it sits: below `graphmoglow.io.bvh`, which builds a file's local rotations with
`axis_rotation` and turns them into world positions with `forward_kinematics` (after
`resample_local` when the frame rate changes); it knows nothing of the file format.
Conventions: ``G_j = G_parent @ R_j`` and ``p_j = p_parent + G_parent @ t_j`` (bone lengths
are exactly the translations' lengths); resampling slerps the local rotations and
interpolates the translations linearly, so bones stay exact, unlike interpolating world
positions.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotation matrices by `angle` (radians) about the x, y or z axis."""
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros((len(angle), 3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]  # the plane the rotation acts in, right-handed
    m[:, axis, axis] = 1.0
    m[:, i, i] = c
    m[:, k, k] = c
    m[:, i, k] = -s
    m[:, k, i] = s
    return m


def forward_kinematics(rot: np.ndarray, trans: np.ndarray, parents: tuple[int, ...] | list[int]) -> np.ndarray:
    """World positions (F, J, 3) from local rotations (F, J, 3, 3) and translations (F, J, 3)."""
    f, j = rot.shape[:2]
    glob = np.empty_like(rot)
    pos = np.empty((f, j, 3))
    for k, p in enumerate(parents):
        if p < 0:
            glob[:, k] = rot[:, k]
            pos[:, k] = trans[:, k]
        else:
            glob[:, k] = glob[:, p] @ rot[:, k]
            pos[:, k] = pos[:, p] + np.einsum("fab,fb->fa", glob[:, p], trans[:, k])
    return pos


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions (..., 4) with weights w (...) in [0, 1]."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)  # shorter arc: q and -q are the same rotation
    dot = np.abs(dot).clip(max=1.0)
    angle = np.arccos(dot)
    sin = np.sin(angle)
    small = sin < 1e-8  # nearly equal rotations: linear interpolation is exact enough
    safe = np.where(small, 1.0, sin)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * angle) / safe)
    b = np.where(small, w, np.sin(w * angle) / safe)
    q = a[..., None] * q0 + b[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def resample_times(n_frames: int, src_fps: float, dst_fps: float) -> np.ndarray:
    """Fractional source-frame indices of the output frames (covering the clip, no extrapolation)."""
    duration = (n_frames - 1) / src_fps
    n_out = int(math.floor(duration * dst_fps + 1e-6)) + 1
    return np.arange(n_out) * (src_fps / dst_fps)


def resample_local(
    rot: np.ndarray, trans: np.ndarray, src_fps: float, dst_fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations by slerp and translations linearly, from `src_fps` to `dst_fps`."""
    f, j = rot.shape[:2]
    s = resample_times(f, src_fps, dst_fps)
    i0 = np.minimum(np.floor(s + 1e-9).astype(int), f - 1)
    i1 = np.minimum(i0 + 1, f - 1)
    w = np.clip(s - i0, 0.0, 1.0)
    quat = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape(f, j, 4)
    q = slerp(quat[i0], quat[i1], np.broadcast_to(w[:, None], (len(s), j)))
    new_rot = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(len(s), j, 3, 3)
    new_trans = trans[i0] * (1.0 - w)[:, None, None] + trans[i1] * w[:, None, None]
    return new_rot, new_trans
