"""Synthetic BVH motions for the data-pipeline tests (no real data: built from a few sines).

`walker` builds a Bandai-style hierarchy (``joint_Root`` above the 21 ``bandai21`` joints,
6 channels on Hips, 3 rotation channels elsewhere, End Sites on the limb tips) walking
forward along a slowly turning path.
"""

from __future__ import annotations

import numpy as np

from graphmoglow.io.bvh import BvhMotion

# name, parent name, offset (cm; y up, +x = the character's left when facing +z)
_JOINTS = [
    ("joint_Root", None, (0, 0, 0)),
    ("Hips", "joint_Root", (0, 90, 0)),
    ("Spine", "Hips", (0, 12, 0)),
    ("Chest", "Spine", (0, 10, 1)),
    ("Neck", "Chest", (0, 20, 0)),
    ("Head", "Neck", (0, 8, 2)),
    ("Shoulder_L", "Chest", (4, 16, 0)),
    ("UpperArm_L", "Shoulder_L", (12, 0, 0)),
    ("LowerArm_L", "UpperArm_L", (0, -27, 0)),
    ("Hand_L", "LowerArm_L", (0, -24, 1)),
    ("Shoulder_R", "Chest", (-4, 16, 0)),
    ("UpperArm_R", "Shoulder_R", (-12, 0, 0)),
    ("LowerArm_R", "UpperArm_R", (0, -27, 0)),
    ("Hand_R", "LowerArm_R", (0, -24, 1)),
    ("UpperLeg_L", "Hips", (9, -4, 0)),
    ("LowerLeg_L", "UpperLeg_L", (0, -40, 1)),
    ("Foot_L", "LowerLeg_L", (0, -41, -1)),
    ("Toes_L", "Foot_L", (0, -7, 12)),
    ("UpperLeg_R", "Hips", (-9, -4, 0)),
    ("LowerLeg_R", "UpperLeg_R", (0, -40, 1)),
    ("Foot_R", "LowerLeg_R", (0, -41, -1)),
    ("Toes_R", "Foot_R", (0, -7, 12)),
]


def walker(frames: int = 90, fps: float = 30.0, speed: float = 4.0, turn_deg: float = 0.5, phase: float = 0.0) -> BvhMotion:
    """A walking-like motion: `speed` cm/frame along a path turning `turn_deg` degrees/frame."""
    names = tuple(j[0] for j in _JOINTS)
    parents = tuple(-1 if p is None else names.index(p) for _, p, _ in _JOINTS)
    offsets = np.array([o for _, _, o in _JOINTS], dtype=np.float64)
    channels = []
    for n in names:
        if n in ("joint_Root", "Hips"):
            channels.append(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"))
        else:
            channels.append(("Zrotation", "Xrotation", "Yrotation"))
    t = np.arange(frames, dtype=np.float64)
    heading = np.radians(turn_deg) * t
    x = np.concatenate([[0.0], np.cumsum(speed * np.sin(heading[:-1]))])
    z = np.concatenate([[0.0], np.cumsum(speed * np.cos(heading[:-1]))])
    step = 2 * np.pi * t / 20.0 + phase  # one stride per 20 frames
    cols = []
    for n, ch in zip(names, channels):
        block = np.zeros((frames, len(ch)))
        if n == "Hips":
            block[:, 0], block[:, 1], block[:, 2] = x + 2 * np.sin(step), 90 + 2 * np.cos(2 * step), z
            block[:, 3] = 3 * np.sin(step)  # roll
            block[:, 5] = np.degrees(heading) + 8 * np.sin(step)  # heading plus pelvis swing
        elif n != "joint_Root":
            side = 1.0 if n.endswith("_L") else -1.0
            amp = 30.0 if ("Leg" in n or "Arm" in n) else 4.0
            block[:, 1] = amp * np.sin(step + (np.pi if "Arm" in n else 0.0)) * side
            block[:, 0] = 5 * np.cos(step + len(n))
            block[:, 2] = 3 * np.sin(step * 0.5 + len(n))
        cols.append(block)
    end_sites = {k: np.array([0.0, 0.0, 5.0]) for k, n in enumerate(names) if n in ("Head", "Hand_L", "Hand_R", "Toes_L", "Toes_R")}
    return BvhMotion(names, parents, offsets, tuple(channels), end_sites, 1.0 / fps, np.concatenate(cols, axis=1))
