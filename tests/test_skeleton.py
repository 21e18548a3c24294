"""Skeleton presets, detection and the dict form (graphmoglow.skeleton)."""

from __future__ import annotations

import pytest

from graphmoglow import skeleton as S
from graphmoglow.errors import GraphMoGlowError


def test_presets_keep_the_paper_indices():
    for skel in S.PRESETS.values():
        assert skel.n_joints == 21 and skel.pose_dim == 63
        assert skel.centre == 10 and skel.heels == (3, 7)
        assert skel.groups["right_arm"] == (18, 19, 20) and skel.groups["left_leg"] == (2, 3, 4)
        perm = skel.mirror_permutation()
        assert [perm[i] for i in perm] == list(range(21))
    assert [S.BANDAI21.names[i] for i in S.BANDAI21.groups["right_arm"]] == ["UpperArm_R", "LowerArm_R", "Hand_R"]
    assert [S.BANDAI21.names[i] for i in S.BANDAI21.groups["left_leg"]] == ["LowerLeg_L", "Foot_L", "Toes_L"]
    assert S.BANDAI21.names[S.BANDAI21.centre] == "Chest"


def test_detect_by_names_and_namings():
    assert S.detect(["joint_Root", *S.BANDAI21.names]).name == "bandai21"
    cg = S.detect(["LHipJoint", *S.CMU21.names])
    assert cg.name == "cmu21" and cg.source_names is None
    asf = S.detect(["lhipjoint", "root", *S._CMU_ASF[1:]])
    assert asf.name == "cmu21" and asf.source_names[0] == "root" and asf.names[0] == "Hips"


def test_unknown_skeleton_lists_missing_joints():
    with pytest.raises(GraphMoGlowError, match="missing"):
        S.detect(["a", "b"])
    with pytest.raises(GraphMoGlowError, match="Toes_L"):
        S.for_source("bandai21", [n for n in S.BANDAI21.names if n != "Toes_L"])
    with pytest.raises(GraphMoGlowError, match="unknown skeleton"):
        S.get("nope")


def test_dict_roundtrip():
    for skel in (S.BANDAI21, S.detect(["root", *S._CMU_ASF[1:]])):
        assert S.Skeleton.from_dict(skel.to_dict()) == skel


def test_invalid_skeleton_rejected():
    with pytest.raises(GraphMoGlowError):
        S.Skeleton("x", ("a", "b"), (-1, 5), 0, (), ())


def test_a_bandai_model_reads_cmu_joints_by_role_and_detect_does_not():
    cgspeed = ["Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RHipJoint", "RightHip", "RightKnee",
               "RightAnkle", "RightToe", "lowerback", "Chest", "Chest2", "lowerneck", "Neck", "Head", "LeftCollar",
               "LeftShoulder", "LeftElbow", "LeftWrist", "LFingers", "RightCollar", "RightShoulder", "RightElbow",
               "RightWrist", "RFingers"]
    assert S.detect(cgspeed).name == "cmu21"  # prepare maps CMU to its own preset, as before
    role = S.for_source("bandai21", cgspeed)
    assert role.name == "bandai21" and role.names == S.BANDAI21.names
    shoulder = role.source_names[role.names.index("Shoulder_L")]
    assert S.source_parts(shoulder) == [("LeftCollar", pytest.approx(0.3)), ("LeftShoulder", 0.7)]
    assert role.source_names[role.names.index("UpperArm_L")] == "LeftShoulder"
    assert S.source_parts("Hips") == [("Hips", 1.0)]
    with pytest.raises(GraphMoGlowError, match="joints expected and not found"):
        S.for_source("bandai21", cgspeed[:-8])
