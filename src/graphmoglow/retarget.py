"""Bring a take of another size or skeleton to a model's proportions, and its fill back.

Where it sits: `reconstruction.job` reads a take of any preset skeleton (`skeleton.PRESETS`:
Bandai, CMU in both namings, iClone, Edinburgh), whose 21 joints are matched to the model's
by role (every preset lists the same 21 roles in the same order), brings it to the model
before filling and the fill back after; observed values are copied from the input
afterwards, so they come back bit-identical.  Two maps:

* **The model's own skeleton, another size** (`fit`, `to_model`, `from_model`): one uniform
  scale `s` (least squares over every bone the take shows, against the model's reference
  bone lengths) on the pose and on the sideways / forward root velocities (rotational
  velocity unchanged); the floor (y = 0) and the root frame stay, so the map is exact and
  invertible.  A bone that still differs from the model's by more than `MAX_BONE_MISMATCH`
  is named in `Proportions.mismatched`; `check` refuses beyond `MAX_BONE_REFUSE`.
* **Another skeleton** (`fit_bones`, `bones_to_model`, `bones_from_model`: a `BoneMap`):
  every bone rebuilt from its parent at the model's length; a limb bone (thigh, shin, upper
  arm, forearm) along the take's own direction frame by frame, a bone whose direction is a
  skeleton's convention (`ALIGNED_BONES`: pelvis -> hip, spine, neck, head, clavicle, toe)
  along it turned by one constant rotation, the take's mean direction onto the model's; the
  pose raised so that its toes are as high, on average, as the model's (takes' floors vary);
  the root velocities scaled by `s`.  A hidden joint comes back hanging from its parent at
  the take's length along the fill's direction.  `check_bones` refuses a take whose
  conventions need more than `MAX_ALIGN_DEG`, `check_typical` one whose observed coordinates
  still lie beyond `MAX_Z` of the model's standard deviations.  Round 9 rebuilt every bone
  along the take's direction, conventions included: CMU's pelvis -> hip bone points down where
  Bandai's points sideways, and the fills went 24-73 cm wrong (docs/log/round-9.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import GraphMoGlowError
from .skeleton import Skeleton

#: a bone whose length differs from the model's by more than this share after scaling is
#: reported (the fill of the joints it carries is less reliable)
MAX_BONE_MISMATCH = 0.15
#: beyond this share the take is refused
MAX_BONE_REFUSE = 0.5
#: below this change of scale a take of the model's own skeleton is left as it is
SCALE_TOLERANCE = 0.03


def bone_lengths_cm(clips: np.ndarray, hidden: np.ndarray | None, skeleton: Skeleton) -> np.ndarray:
    """(bones,) median length of every bone over the frames where both its joints are
    observed, over all sequences; NaN for a bone never observed."""
    parent, child = np.array(skeleton.bones).T
    m = skeleton.n_joints
    pose = np.asarray(clips, dtype=np.float64)[..., : 3 * m].reshape(-1, m, 3)
    lengths = np.linalg.norm(pose[:, child] - pose[:, parent], axis=-1)
    if hidden is not None:
        h = np.asarray(hidden, dtype=bool).reshape(-1, m)
        lengths = np.where(h[:, child] | h[:, parent], np.nan, lengths)
    out = np.full(len(parent), np.nan)
    for b in range(len(parent)):
        col = lengths[:, b][np.isfinite(lengths[:, b])]
        if col.size:
            out[b] = np.median(col)
    return out


@dataclass
class Proportions:
    """How a take maps to a model: ``model = s * take`` (pose and root velocities)."""

    scale: float
    take_bone_cm: np.ndarray
    model_bone_cm: np.ndarray
    bone_names: list[str] = field(default_factory=list)

    @property
    def residual(self) -> np.ndarray:
        """(bones,) relative length difference after scaling, NaN where not observed."""
        return self.scale * self.take_bone_cm / self.model_bone_cm - 1.0

    @property
    def mismatched(self) -> dict[str, float]:
        """Bones off by more than `MAX_BONE_MISMATCH` after scaling -> their share."""
        r = self.residual
        return {n: round(float(v), 3) for n, v in zip(self.bone_names, r) if np.isfinite(v) and abs(v) > MAX_BONE_MISMATCH}

    @property
    def identity(self) -> bool:
        return self.scale == 1.0

    def summary(self) -> dict:
        r = self.residual
        return {"scale": round(self.scale, 5), "max_bone_mismatch": round(float(np.nanmax(np.abs(r))), 3),
                "mismatched_bones": self.mismatched}


def fit(clips: np.ndarray, hidden: np.ndarray | None, skeleton: Skeleton, model_bone_cm: np.ndarray,
        same_skeleton: bool) -> Proportions:
    """The take's scale to the model (least squares over observed bones); a take of the
    model's own skeleton whose scale is within `SCALE_TOLERANCE` of 1 is left unscaled."""
    take = bone_lengths_cm(clips, hidden, skeleton)
    model = np.asarray(model_bone_cm, dtype=np.float64)
    if model.shape != take.shape:
        raise GraphMoGlowError(f"the model has {model.size} reference bone lengths, the skeleton {take.size} bones")
    ok = np.isfinite(take) & (take > 0) & np.isfinite(model)
    if not ok.any():
        raise GraphMoGlowError("no bone of the take is observed in any frame: its size cannot be matched to the model's")
    s = float((model[ok] * take[ok]).sum() / (take[ok] ** 2).sum())
    if same_skeleton and abs(s - 1.0) <= SCALE_TOLERANCE:
        s = 1.0
    names = [skeleton.names[c] for _, c in skeleton.bones]
    return Proportions(s, take, model, names)


def check(prop: Proportions, source: str) -> None:
    """Refuse a take whose proportions are too far from the model's (one line, naming the bone)."""
    r = prop.residual
    worst = int(np.nanargmax(np.abs(r)))
    if abs(r[worst]) > MAX_BONE_REFUSE:
        raise GraphMoGlowError(
            f"{source}: bone {prop.bone_names[worst]} is {100 * r[worst]:+.0f} % of the model's length after scaling "
            f"the take by {prop.scale:.3f} (limit +-{100 * MAX_BONE_REFUSE:.0f} %): the skeleton is too far from "
            "the one the model was trained on")


def _apply(clips: np.ndarray, factor: float, n_joints: int) -> np.ndarray:
    out = np.array(clips, dtype=np.float64, copy=True)
    out[..., : 3 * n_joints] *= factor
    out[..., 3 * n_joints : 3 * n_joints + 2] *= factor  # sideways / forward cm per frame
    return out.astype(np.asarray(clips).dtype)


def to_model(clips: np.ndarray, prop: Proportions, n_joints: int) -> np.ndarray:
    """The take in the model's proportions (a copy; unchanged values when the scale is 1)."""
    return np.array(clips, copy=True) if prop.identity else _apply(clips, prop.scale, n_joints)


def from_model(clips: np.ndarray, prop: Proportions, n_joints: int) -> np.ndarray:
    """A fill in the model's proportions brought back to the take's."""
    return np.array(clips, copy=True) if prop.identity else _apply(clips, 1.0 / prop.scale, n_joints)


def reference_bones_of(model, info: dict, estimate: bool = True) -> np.ndarray | None:
    """The model's reference bone lengths (cm): stored by `checkpoint.export_weights` with
    the training split's lengths; for an older checkpoint, with `estimate`, the bone lengths
    of its mean pose (shorter than the true ones for swinging limbs, by a few per cent), else None."""
    stored = (info.get("data") or {}).get("bone_length_cm")
    if stored is not None:
        return np.asarray(stored, dtype=np.float64)
    if not estimate:
        return None
    mean = model.mean.detach().cpu().double().numpy()[None, None]
    return bone_lengths_cm(mean, None, model.skeleton)


# -- another skeleton: every bone at the model's length, the torso's conventions aligned ----
#: bones (by the model's child joint name) whose direction is a skeleton's *convention* more than
#: motion: the pelvis -> hip and chest -> clavicle offsets, the spine chain, the neck and head, the
#: foot -> toe.  Their mean direction in the root frame is rotated onto the model's (one constant
#: rotation per bone); every other bone (thigh, shin, upper arm, forearm) keeps the take's
#: direction frame by frame.  Lengths are the model's for all.
ALIGNED_BONES = ("UpperLeg_L", "UpperLeg_R", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "Shoulder_R",
                 "UpperArm_L", "UpperArm_R", "Toes_L", "Toes_R")
#: a take whose aligned bones need more than this rotation (degrees) is refused
MAX_ALIGN_DEG = 60.0
#: a take whose observed coordinates, in the model's proportions, lie further than this many of
#: the model's standard deviations from its mean is refused (Bandai's own splits reach 21)
MAX_Z = 30.0


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector a onto unit vector b."""
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-9:  # opposite: half a turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


@dataclass
class BoneMap:
    """How a take of another skeleton maps to a model: per bone (`Skeleton.bones` order) the
    take's and the model's length and the rotation of its direction (identity for a limb bone);
    `scale` (the least-squares size ratio, `fit`) takes the root's height and the root velocities."""

    scale: float
    take_bone_cm: np.ndarray
    model_bone_cm: np.ndarray
    rotations: np.ndarray  # (bones, 3, 3)
    bone_names: list[str]
    lift_cm: float = 0.0  # the model's pose is raised by this (`bones_to_model`)

    @property
    def identity(self) -> bool:
        return False

    @property
    def align_deg(self) -> np.ndarray:
        return np.degrees(np.arccos(np.clip((np.trace(self.rotations, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))

    def summary(self) -> dict:
        ratio = self.model_bone_cm / self.take_bone_cm
        worst = int(np.nanargmax(self.align_deg))
        return {"kind": "per-bone", "scale": round(self.scale, 5), "lift_cm": round(self.lift_cm, 2),
                "length_ratio": {n: round(float(r), 3) for n, r in zip(self.bone_names, ratio)},
                "max_align_deg": round(float(self.align_deg[worst]), 1), "max_align_bone": self.bone_names[worst]}


def _pose(clips: np.ndarray, m: int) -> np.ndarray:
    return np.asarray(clips, dtype=np.float64)[..., : 3 * m].reshape(*np.shape(clips)[:-1], m, 3)


def fit_bones(clips: np.ndarray, hidden: np.ndarray | None, skeleton: Skeleton, model_bone_cm: np.ndarray,
              model_mean_pose: np.ndarray) -> BoneMap:
    """The `BoneMap` of a take: lengths from its observed frames (a bone never observed takes the
    model's over `fit`'s scale), rotations of the `ALIGNED_BONES` from the take's mean direction
    onto the model's mean pose's (`model_mean_pose` (M, 3), root frame)."""
    m = skeleton.n_joints
    if any(p >= c for p, c in skeleton.bones):
        raise GraphMoGlowError(f"skeleton {skeleton.name}: a joint precedes its parent; per-bone retargeting needs parents first")
    prop = fit(clips, hidden, skeleton, model_bone_cm, same_skeleton=False)
    pose = _pose(clips, m)
    seen = np.ones(pose.shape[:-1], bool) if hidden is None else ~np.asarray(hidden, bool)
    take_len = np.where(np.isfinite(prop.take_bone_cm), prop.take_bone_cm, prop.model_bone_cm / prop.scale)
    rotations = np.repeat(np.eye(3)[None], len(skeleton.bones), axis=0)
    names = [skeleton.names[c] for _, c in skeleton.bones]
    for b, (p, c) in enumerate(skeleton.bones):
        if names[b] not in ALIGNED_BONES:
            continue
        both = seen[..., p] & seen[..., c]
        if not both.any():
            continue
        v = (pose[..., c, :] - pose[..., p, :])[both]
        u = (v / np.linalg.norm(v, axis=-1, keepdims=True)).mean(0)
        want = model_mean_pose[c] - model_mean_pose[p]
        rotations[b] = _rotation_between(u / np.linalg.norm(u), want / np.linalg.norm(want))
    bm = BoneMap(prop.scale, take_len, np.asarray(model_bone_cm, np.float64), rotations, names)
    # the floor: the rebuilt pose is raised so that its toes are, on average, as high as the model's
    # (a take's own floor may be anywhere: iClone exports with the hips at y = 0 are common)
    toes = [skeleton.index(j) for j in ("Toes_L", "Toes_R") if j in skeleton.names]
    rebuilt = _pose(bones_to_model(clips, np.zeros(pose.shape[:-1], bool) if hidden is None else hidden, skeleton, bm), m)
    height = rebuilt[..., toes, 1][seen[..., toes]] if toes else np.zeros(0)
    height = height[np.isfinite(height)]
    if height.size:
        bm.lift_cm = float(np.mean(model_mean_pose[toes, 1]) - height.mean())
    return bm


def check_bones(bm: BoneMap, source: str) -> None:
    """Refuse a take whose conventions are too far from the model's (one line, naming the bone)."""
    worst = int(np.nanargmax(bm.align_deg))
    if bm.align_deg[worst] > MAX_ALIGN_DEG:
        raise GraphMoGlowError(f"{source}: bone {bm.bone_names[worst]} points {bm.align_deg[worst]:.0f} degrees away "
                               f"from the model's (limit {MAX_ALIGN_DEG:.0f}): the skeleton is too far from the one "
                               "the model was trained on")


def bones_to_model(clips: np.ndarray, hidden: np.ndarray, skeleton: Skeleton, bm: BoneMap) -> np.ndarray:
    """The take in the model's skeleton: the root scaled, every bone rebuilt from its parent at the
    model's length along the take's (rotated) direction; an observed joint below a hidden one hangs
    from its nearest observed ancestor, the take's offset scaled by the chain's length ratio; hidden
    joints are NaN (the start fills them).  Controls: velocities scaled, rotation unchanged."""
    m = skeleton.n_joints
    pose = _pose(clips, m)
    seen = ~np.asarray(hidden, bool)
    out = np.full_like(pose, np.nan)
    root = skeleton.parents.index(-1)
    out[..., root, :] = np.where(seen[..., root, None], pose[..., root, :] * bm.scale, np.nan)
    bone_of = {c: b for b, (_, c) in enumerate(skeleton.bones)}
    for b, (p, c) in enumerate(skeleton.bones):  # parents come first (`fit_bones` checks)
        v = pose[..., c, :] - pose[..., p, :]
        direct = out[..., p, :] + bm.model_bone_cm[b] * (v / np.linalg.norm(v, axis=-1, keepdims=True)) @ bm.rotations[b].T
        # an observed joint whose parent is hidden: from the nearest observed ancestor (where there is one)
        hang = np.full_like(direct, np.nan)
        a, ratio_num, ratio_den = p, bm.model_bone_cm[b], bm.take_bone_cm[b]
        while a != root:
            ratio_num, ratio_den = ratio_num + bm.model_bone_cm[bone_of[a]], ratio_den + bm.take_bone_cm[bone_of[a]]
            a = skeleton.parents[a]
            here = np.isnan(hang[..., 0]) & seen[..., a] & ~seen[..., p]
            hang[here] = (out[..., a, :] + (pose[..., c, :] - pose[..., a, :]) * (ratio_num / ratio_den))[here]
        out[..., c, :] = np.where(seen[..., c, None], np.where(seen[..., p, None], direct, hang), np.nan)
    out[..., 1] += bm.lift_cm
    res = np.array(clips, dtype=np.float64, copy=True)
    res[..., : 3 * m] = out.reshape(*out.shape[:-2], 3 * m)
    res[..., 3 * m : 3 * m + 2] *= bm.scale
    return res.astype(np.asarray(clips).dtype)


def bones_from_model(filled: np.ndarray, clips: np.ndarray, hidden: np.ndarray, skeleton: Skeleton,
                     bm: BoneMap) -> np.ndarray:
    """A fill in the model's skeleton brought back: each hidden joint hangs from its parent in the
    take (observed, or itself brought back) at the take's length, along the fill's direction with
    the bone's rotation undone; observed values and controls are the take's, bit for bit."""
    m = skeleton.n_joints
    fill = _pose(filled, m).copy()
    pose = _pose(clips, m).copy()
    hid = np.asarray(hidden, bool)
    root = skeleton.parents.index(-1)
    fill[..., 1] -= bm.lift_cm
    pose[..., root, :] = np.where(hid[..., root, None], fill[..., root, :] / bm.scale, pose[..., root, :])
    for b, (p, c) in enumerate(skeleton.bones):
        v = fill[..., c, :] - fill[..., p, :]
        back = pose[..., p, :] + bm.take_bone_cm[b] * (v / np.linalg.norm(v, axis=-1, keepdims=True)) @ bm.rotations[b]
        pose[..., c, :] = np.where(hid[..., c, None], back, pose[..., c, :])
    out = np.array(clips, copy=True)
    flat = pose.reshape(*pose.shape[:-2], 3 * m).astype(out.dtype)
    out[..., : 3 * m] = np.where(np.repeat(hid, 3, axis=-1), flat, out[..., : 3 * m])
    return out


def check_typical(work: np.ndarray, hidden: np.ndarray, mean: np.ndarray, std: np.ndarray, skeleton: Skeleton,
                  source: str) -> float:
    """The largest |z| of the take's observed coordinates in the model's proportions against the
    model's per-channel mean and std (returned); beyond `MAX_Z` the take is refused, naming the joint."""
    m = skeleton.n_joints
    z = np.abs((_pose(work, m) - np.reshape(mean[: 3 * m], (m, 3))) / np.reshape(std[: 3 * m], (m, 3)))
    z = np.where(np.asarray(hidden, bool)[..., None], 0.0, np.nan_to_num(z, nan=0.0))
    worst = np.unravel_index(int(np.argmax(z)), z.shape)
    if z[worst] > MAX_Z:
        raise GraphMoGlowError(f"{source}: joint {skeleton.names[worst[-2]]} lies {z[worst]:.0f} of the model's standard "
                               f"deviations from its training data after retargeting (limit {MAX_Z:.0f}): the skeleton "
                               "or the motion is too far from the one the model was trained on")
    return float(z.max())
