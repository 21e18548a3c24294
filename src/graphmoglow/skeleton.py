"""Skeletons as data: joint names, parents, centre, left/right pairs, heels, marker groups.

Nothing else in the package assumes 21 joints or a joint order; everything reads it from a
`Skeleton`, which also travels inside every prepared data set (``meta.json``) and every
checkpoint.  The presets map source skeletons (Bandai, CMU, iClone) onto the 21-joint graph
of the paper (Holden / Edinburgh order: hips; left leg; right leg; spine, chest, neck,
head; left arm; right arm), so the paper's marker indices (right arm 18, 19, 20; left leg
2, 3, 4; heels 3, 7; centre 10) keep their meaning on every preset.

`detect(joint_names)` picks the preset whose joints all occur in a file (``--skeleton
auto``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

from .errors import GraphMoGlowError


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree of named joints (the graph the S-GCN convolves over).

    Arguments:
        name: preset name, or a free label.
        names: joint names, in the order of the pose channels (joint j owns channels
            3j, 3j+1, 3j+2 = x, y, z).
        parents: parent index per joint, -1 for the root; a parent precedes its child.
        centre: index of the graph centre used by the spatial-configuration partition.
        pairs: (left, right) index pairs swapped by lateral mirroring.
        heels: joint indices whose horizontal speed defines footsteps.
        groups: named marker sets (e.g. ``right_arm``) as tuples of joint indices.
        units: length unit of positions (``cm``).
        source_names: for each joint, the name it has in the source file, where that
            differs from ``names`` (used to pick joints out of a larger BVH hierarchy).
    """

    name: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    centre: int
    pairs: tuple[tuple[int, int], ...]
    heels: tuple[int, ...]
    groups: dict[str, tuple[int, ...]] = field(default_factory=dict)
    units: str = "cm"
    source_names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.names)
        if len(self.parents) != n:
            raise GraphMoGlowError(f"skeleton {self.name}: {n} names but {len(self.parents)} parents")
        if len(set(self.names)) != n:
            raise GraphMoGlowError(f"skeleton {self.name}: duplicate joint names")
        for j, p in enumerate(self.parents):
            if (j == 0) != (p == -1) or p >= j:
                raise GraphMoGlowError(
                    f"skeleton {self.name}: joint {j} ({self.names[j]}) has parent {p}; "
                    "joint 0 must be the only root and parents must precede children"
                )
        used = [self.centre, *self.heels, *(i for p in self.pairs for i in p)]
        used += [i for g in self.groups.values() for i in g]
        if any(not 0 <= i < n for i in used):
            raise GraphMoGlowError(f"skeleton {self.name}: a joint index is out of range 0..{n - 1}")
        if self.source_names is not None and len(self.source_names) != n:
            raise GraphMoGlowError(f"skeleton {self.name}: source_names has the wrong length")

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def pose_dim(self) -> int:
        """Number of pose channels (3 per joint)."""
        return 3 * len(self.names)

    @property
    def bones(self) -> list[tuple[int, int]]:
        """(parent, child) index pairs, one per non-root joint."""
        return [(p, j) for j, p in enumerate(self.parents) if p >= 0]

    def mirror_permutation(self) -> list[int]:
        """Joint permutation that swaps every left/right pair (an involution)."""
        perm = list(range(self.n_joints))
        for a, b in self.pairs:
            perm[a], perm[b] = b, a
        return perm

    def index(self, joint: str | int) -> int:
        """Index of a joint given by name (either naming) or by number."""
        if isinstance(joint, int) or (isinstance(joint, str) and joint.strip().isdigit()):
            i = int(joint)
            if not 0 <= i < self.n_joints:
                raise GraphMoGlowError(f"joint index {i} out of range 0..{self.n_joints - 1}")
            return i
        for table in (self.names, self.source_names or ()):
            if joint in table:
                return table.index(joint)
        raise GraphMoGlowError(
            f"unknown joint {joint!r} for skeleton {self.name}; joints are: {', '.join(self.names)}"
        )

    def to_dict(self) -> dict:
        """JSON form stored in meta.json and checkpoints (groups map to joint *names*)."""
        d = {
            "name": self.name,
            "names": list(self.names),
            "parents": list(self.parents),
            "centre": self.centre,
            "pairs": [list(p) for p in self.pairs],
            "heels": list(self.heels),
            "groups": {k: [self.names[i] for i in v] for k, v in self.groups.items()},
            "units": self.units,
        }
        if self.source_names is not None:
            d["source_names"] = list(self.source_names)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Skeleton":
        """Inverse of `to_dict`; groups may hold joint names or indices."""
        try:
            names = tuple(d["names"])

            def idx(v: str | int) -> int:
                return names.index(v) if isinstance(v, str) else int(v)

            return cls(
                name=str(d.get("name", "custom")),
                names=names,
                parents=tuple(int(p) for p in d["parents"]),
                centre=idx(d["centre"]),
                pairs=tuple((idx(a), idx(b)) for a, b in d["pairs"]),
                heels=tuple(idx(h) for h in d["heels"]),
                groups={k: tuple(idx(v) for v in vs) for k, vs in d.get("groups", {}).items()},
                units=str(d.get("units", "cm")),
                source_names=tuple(d["source_names"]) if d.get("source_names") else None,
            )
        except (KeyError, ValueError, TypeError) as e:
            raise GraphMoGlowError(f"malformed skeleton description: {e}") from None


# --- presets ---------------------------------------------------------------------------

#: Parents of the Holden / Edinburgh 21-joint layout used by MoGlow.
EDINBURGH_PARENTS = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 11, 13, 14, 15, 11, 17, 18, 19)
_PAIRS = tuple((l, r) for l, r in zip((1, 2, 3, 4, 13, 14, 15, 16), (5, 6, 7, 8, 17, 18, 19, 20)))
_GROUPS = {"right_arm": (18, 19, 20), "left_leg": (2, 3, 4), "left_arm": (14, 15, 16), "right_leg": (6, 7, 8)}

EDINBURGH_NAMES = (
    "Hips", "LeftHip", "LeftKnee", "LeftHeel", "LeftToe", "RightHip", "RightKnee", "RightHeel",
    "RightToe", "LowerBack", "Spine", "Neck", "Head", "LeftShoulder", "LeftElbow", "LeftHand",
    "LeftHandIndex", "RightShoulder", "RightElbow", "RightHand", "RightHandIndex",
)


def _preset(name: str, names: Sequence[str], parents: Sequence[int], source: Sequence[str] | None = None) -> Skeleton:
    return Skeleton(
        name=name,
        names=tuple(names),
        parents=tuple(parents),
        centre=10,
        pairs=_PAIRS,
        heels=(3, 7),
        groups=dict(_GROUPS),
        source_names=tuple(source) if source is not None else None,
    )


EDINBURGH21 = _preset("edinburgh21", EDINBURGH_NAMES, EDINBURGH_PARENTS)

_BANDAI_NAMES = (
    "Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R",
    "Toes_R", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
    "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
)
# Bandai's shoulders hang from the chest (10), not from the neck as in Edinburgh.
BANDAI21 = _preset(
    "bandai21", _BANDAI_NAMES, (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 10, 13, 14, 15, 10, 17, 18, 19)
)

_CMU_CGSPEED = (
    "Hips", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RightHip", "RightKnee", "RightAnkle",
    "RightToe", "Chest", "Chest2", "Neck", "Head", "LeftShoulder", "LeftElbow", "LeftWrist",
    "LFingers", "RightShoulder", "RightElbow", "RightWrist", "RFingers",
)
_CMU_ASF = (
    "root", "lfemur", "ltibia", "lfoot", "ltoes", "rfemur", "rtibia", "rfoot", "rtoes", "upperback",
    "thorax", "upperneck", "head", "lhumerus", "lradius", "lwrist", "lfingers", "rhumerus", "rradius",
    "rwrist", "rfingers",
)
CMU21 = _preset("cmu21", _CMU_CGSPEED, EDINBURGH_PARENTS)

_ICLONE = (
    "CC_Base_Hip", "CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_L_Foot", "CC_Base_L_ToeBase",
    "CC_Base_R_Thigh", "CC_Base_R_Calf", "CC_Base_R_Foot", "CC_Base_R_ToeBase", "CC_Base_Spine01",
    "CC_Base_Spine02", "CC_Base_NeckTwist02", "CC_Base_Head", "CC_Base_L_Upperarm", "CC_Base_L_Forearm",
    "CC_Base_L_Hand", "CC_Base_L_Mid1", "CC_Base_R_Upperarm", "CC_Base_R_Forearm", "CC_Base_R_Hand",
    "CC_Base_R_Mid1",
)
ICLONE21 = _preset("iclone21", _ICLONE, EDINBURGH_PARENTS)

PRESETS: dict[str, Skeleton] = {s.name: s for s in (EDINBURGH21, BANDAI21, CMU21, ICLONE21)}

#: Alternative source namings per preset, tried in order by `detect`.
_NAMINGS: dict[str, tuple[tuple[str, ...], ...]] = {
    "edinburgh21": (EDINBURGH_NAMES,),
    "bandai21": (_BANDAI_NAMES,),
    "cmu21": (_CMU_CGSPEED, _CMU_ASF),
    "iclone21": (_ICLONE,),
}


#: Other skeletons' joints by *role* in a preset's layout: the joint of another capture setup that
#: sits where the preset's joint sits (Bandai's Shoulder_L is the clavicle's root, its UpperArm_L
#: the shoulder, ...); ``A>B@f`` is a point a fraction f of the way from joint A to joint B
#: (`source_parts`: CMU's collar starts at the spine, so Bandai's Shoulder, out on the clavicle, is
#: 0.7 of the way from the collar to the shoulder, as Bandai's 13.9 + 5.3 cm chest -> shoulder -> upper
#: arm).  `for_source` tries them after the preset's own namings, so that a model of
#: that preset reads such a take directly (`reconstruct`); `detect` never uses them, so `prepare`
#: maps each skeleton to its own preset as before.
_ROLE_NAMINGS: dict[str, tuple[tuple[str, ...], ...]] = {
    "bandai21": (
        # CMU, cgspeed BVH release
        ("Hips", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RightHip", "RightKnee", "RightAnkle", "RightToe",
         "Chest", "Chest2", "Neck", "Head", "LeftCollar>LeftShoulder@0.7", "LeftShoulder", "LeftElbow", "LeftWrist",
         "RightCollar>RightShoulder@0.7", "RightShoulder", "RightElbow", "RightWrist"),
        # CMU, BVH converted from the ASF/AMC originals
        ("root", "lfemur", "ltibia", "lfoot", "ltoes", "rfemur", "rtibia", "rfoot", "rtoes", "upperback",
         "thorax", "upperneck", "head", "lclavicle>lhumerus@0.7", "lhumerus", "lradius", "lwrist",
         "rclavicle>rhumerus@0.7", "rhumerus", "rradius", "rwrist"),
        # iClone / Character Creator
        ("CC_Base_Hip", "CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_L_Foot", "CC_Base_L_ToeBase", "CC_Base_R_Thigh",
         "CC_Base_R_Calf", "CC_Base_R_Foot", "CC_Base_R_ToeBase", "CC_Base_Spine01", "CC_Base_Spine02",
         "CC_Base_NeckTwist02", "CC_Base_Head", "CC_Base_L_Clavicle>CC_Base_L_Upperarm@0.7", "CC_Base_L_Upperarm",
         "CC_Base_L_Forearm", "CC_Base_L_Hand", "CC_Base_R_Clavicle>CC_Base_R_Upperarm@0.7", "CC_Base_R_Upperarm",
         "CC_Base_R_Forearm", "CC_Base_R_Hand"),
    ),
}


def source_parts(name: str) -> list[tuple[str, float]]:
    """The file joints a source name stands for, with weights: ``A`` -> [(A, 1)]; ``A>B@f`` ->
    [(A, 1 - f), (B, f)] (a point on the segment A -> B)."""
    if ">" not in name:
        return [(name, 1.0)]
    a, _, rest = name.partition(">")
    b, _, f = rest.partition("@")
    w = float(f) if f else 0.5
    return [(a, 1.0 - w), (b, w)]


def get(name: str) -> Skeleton:
    """A preset by name."""
    try:
        return PRESETS[name]
    except KeyError:
        raise GraphMoGlowError(f"unknown skeleton {name!r}; presets: {', '.join(PRESETS)}, auto") from None


def for_source(name: str, joint_names: Iterable[str]) -> Skeleton:
    """Preset `name` with `source_names` set to the naming that `joint_names` uses: one of the
    preset's own, else another skeleton's joints by role (`_ROLE_NAMINGS`).

    Raises an error listing the joints that were expected and not found.
    """
    present = set(joint_names)
    base = get(name)
    best_missing: list[str] | None = None
    for naming in (*_NAMINGS[name], *_ROLE_NAMINGS.get(name, ())):
        missing = [n for n in naming if any(p not in present for p, _ in source_parts(n))]
        if not missing:
            if naming == base.names:
                return base
            return Skeleton(**{**base.__dict__, "source_names": naming})
        if best_missing is None or len(missing) < len(best_missing):
            best_missing = missing
    raise GraphMoGlowError(
        f"skeleton {name}: joints expected and not found: {', '.join(best_missing or [])}"
    )


def detect(joint_names: Iterable[str]) -> Skeleton:
    """The first preset whose joints (in any of its namings) all occur in `joint_names`."""
    joint_names = list(joint_names)
    present = set(joint_names)
    report = []
    for name, namings in _NAMINGS.items():
        for naming in namings:
            missing = [n for n in naming if n not in present]
            if not missing:
                return for_source(name, joint_names)
            report.append(f"{name}: missing {', '.join(missing[:6])}{' ...' if len(missing) > 6 else ''}")
    raise GraphMoGlowError(
        "unknown skeleton (no preset matches the joint names); " + "; ".join(report)
    )


def resolve(spec: str, joint_names: Iterable[str]) -> Skeleton:
    """``--skeleton`` value: ``auto`` or a preset name, checked against a file's joints."""
    return detect(joint_names) if spec == "auto" else for_source(spec, joint_names)
