"""BVH export of sequence files: joint rotations solved from joint positions.

`graphmoglow export IN.npz --bvh OUT.bvh [--index i]` turns one sequence (features, cm;
see `graphmoglow.io.sequence.load_sequence`) into a single-root BVH on the data's skeleton
that standard importers (Blender, three.js BVHLoader) open.  It sits at the end of the
pipeline, next to `graphmoglow.viz`, and writes through `graphmoglow.io.bvh.write_bvh`.

How the file is built (`positions_to_bvh`):

* World positions come from `features.to_world` (root trajectory integrated from the
  controls, starting at the file's ``origin``); y is up, units cm.
* Rest pose (the OFFSETs): each bone's length is its median length over the sequence;
  its direction is the direction of that bone in the sequence's *mean root-local pose*
  (every frame's pose in its own root frame, averaged), so the rest pose is the
  character's average posture facing +z.  This works for every skeleton without a
  hand-written T-pose, and keeps the solved rotations small.
* Rotations: for each joint, the global rotation taking its rest child directions to the
  observed ones: the minimal rotation (swing) for a joint with one child, a weighted
  Kabsch (orthogonal Procrustes) fit for joints with several children (the root, the chest);
  leaves keep their parent's rotation.  Local rotation = parent global^T @ global.
  Positions are reproduced exactly where the observed bone lengths equal the medians and
  a multi-child joint's children keep their rest angles (true of any BVH-derived data);
  otherwise the error is the stretch of the bone.
* Channels: ROOT ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every
  other joint ``Zrotation Xrotation Yrotation`` (intrinsic ZXY, degrees).  Leaves end in an
  ``End Site`` that continues the last bone by a quarter of its length (importers need a
  non-zero tail).
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import GraphMoGlowError
from .features import split, to_world
from .io.bvh import BvhMotion, write_bvh
from .io.sequence import FALLBACK_FPS
from .skeleton import Skeleton

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
EULER = "ZXY"  # scipy: upper case = intrinsic, i.e. R = Rz @ Rx @ Ry as in the BVH channels


def _children(parents: tuple[int, ...]) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _swing(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(T, 3, 3) minimal rotations taking unit vector u (3,) onto unit vectors v (T, 3)."""
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    c = np.clip(v @ u, -1.0, 1.0)
    angle = np.arctan2(s, c)
    # Antiparallel case: any axis perpendicular to u will do.
    perp = np.cross(u, [1.0, 0.0, 0.0])
    if np.linalg.norm(perp) < 1e-6:
        perp = np.cross(u, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    unit = np.where(s[:, None] > 1e-9, axis / np.maximum(s, 1e-12)[:, None], perp)
    return Rotation.from_rotvec(unit * angle[:, None]).as_matrix()


def _kabsch(rest: np.ndarray, obs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations R minimising sum_k w_k |R rest_k - obs_tk|^2; rest (K, 3), obs (T, K, 3)."""
    h = np.einsum("k,tki,kj->tij", weights, obs, rest)  # sum_k w obs rest^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones((len(h), 3))
    fix[:, 2] = d  # avoid reflections
    return u @ (fix[:, :, None] * vt)


def positions_to_bvh(world: np.ndarray, local_pose: np.ndarray, skeleton: Skeleton, fps: float) -> BvhMotion:
    """A BvhMotion reproducing world positions (T, M, 3) cm on `skeleton`.

    `local_pose` (T, M, 3) is the same motion in each frame's root frame (for the rest pose).
    """
    world = np.asarray(world, dtype=np.float64)
    if not np.isfinite(world).all():
        raise GraphMoGlowError("the sequence has missing (NaN) markers; reconstruct it before exporting")
    t_len, m, _ = world.shape
    parents = skeleton.parents
    kids = _children(parents)
    lengths = np.zeros(m)
    rest_dir = np.zeros((m, 3))
    mean_local = local_pose.mean(axis=0)
    for j, p in enumerate(parents):
        if p < 0:
            continue
        lengths[j] = np.median(np.linalg.norm(world[:, j] - world[:, p], axis=-1))
        d = mean_local[j] - mean_local[p]
        n = np.linalg.norm(d)
        rest_dir[j] = d / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
    offsets = rest_dir * lengths[:, None]

    glob = np.zeros((t_len, m, 3, 3))
    for j in range(m):
        if not kids[j]:
            glob[:, j] = glob[:, parents[j]] if parents[j] >= 0 else np.eye(3)
            continue
        obs = world[:, kids[j]] - world[:, j : j + 1]  # (T, K, 3)
        obs = obs / np.maximum(np.linalg.norm(obs, axis=-1, keepdims=True), 1e-9)
        if len(kids[j]) == 1:
            glob[:, j] = _swing(rest_dir[kids[j][0]], obs[:, 0])
        else:
            # Weight by bone length: long bones pin the orientation best.
            glob[:, j] = _kabsch(rest_dir[kids[j]], obs, lengths[kids[j]] / lengths[kids[j]].sum())
    local = glob.copy()
    for j, p in enumerate(parents):
        if p >= 0:
            local[:, j] = np.swapaxes(glob[:, p], -1, -2) @ glob[:, j]
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler(EULER, degrees=True).reshape(t_len, m, 3)
    columns = [world[:, 0]]  # root position (X, Y, Z)
    for j in range(m):
        columns.append(euler[:, j])  # Z, X, Y angles, the channel order
    values = np.concatenate(columns, axis=1)
    end_sites = {j: offsets[j] * 0.25 for j in range(m) if not kids[j]}
    root_offset = world[0, 0].copy()
    offsets = offsets.copy()
    offsets[0] = root_offset  # replaced by the position channels; kept for importers' rest pose
    return BvhMotion(
        names=tuple(skeleton.names),
        parents=tuple(parents),
        offsets=offsets,
        channels=tuple(ROOT_CHANNELS if p < 0 else JOINT_CHANNELS for p in parents),
        end_sites=end_sites,
        frame_time=1.0 / fps,
        values=values,
    )


def sequence_to_bvh(clips: np.ndarray, skeleton: Skeleton, fps: float, origin: np.ndarray | None = None) -> BvhMotion:
    """BvhMotion of one sequence of features (T, D) cm."""
    clips = np.asarray(clips, dtype=np.float64)
    world = to_world(clips[None], None if origin is None else np.asarray(origin)[None])[0]
    pose, _ = split(clips)
    return positions_to_bvh(world, pose, skeleton, fps)


# --- command line ----------------------------------------------------------------------------


def add_export_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="sequence file (.npz) from generate / reconstruct, or any npz with 'clips'")
    p.add_argument("--bvh", required=True, help="BVH file to write")
    p.add_argument("--index", type=int, default=0, help="which sequence of the file (default 0)")
    p.add_argument("--skeleton", default=None, help="preset if the file has no header (default edinburgh21)")
    p.add_argument("--fps", type=float, default=None, help=f"frame rate (default: the file's fps, else {FALLBACK_FPS:g})")


def export_command(args: argparse.Namespace) -> int:
    from .io.sequence import load_sequence

    seq = load_sequence(args.input)
    n = seq.clips.shape[0]
    if not -n <= args.index < n:
        raise GraphMoGlowError(f"{args.input}: --index {args.index} out of range (file has {n} sequences)")
    i = args.index % n
    if np.isnan(seq.clips[i]).any():
        raise GraphMoGlowError(f"{args.input}: sequence {i} has missing (NaN) markers; run graphmoglow reconstruct first")
    motion = sequence_to_bvh(seq.clips[i], seq.skeleton(args.skeleton), args.fps or seq.fps, seq.origin[i])
    write_bvh(args.bvh, motion, precision=8)
    print(f"wrote {args.bvh}: {len(motion.names)} joints, {motion.n_frames} frames at {1 / motion.frame_time:g} fps")
    return 0
