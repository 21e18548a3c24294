"""`graphmoglow.retarget`: a take of another size brought to a model's proportions and back."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow import retarget as rt
from graphmoglow import skeleton as sk
from graphmoglow.errors import GraphMoGlowError
from motion_fixtures import walking_clips

SKEL = sk.BANDAI21


def _clips():
    return walking_clips(3, 20, np.random.default_rng(0))


def test_scale_is_recovered_and_the_round_trip_is_exact_to_rounding():
    model = _clips()
    ref = rt.bone_lengths_cm(model, None, SKEL)
    take = model.copy()
    take[..., :63] *= 0.8  # a smaller actor, same motion
    take[..., 63:65] *= 0.8
    prop = rt.fit(take, None, SKEL, ref, same_skeleton=False)
    assert prop.scale == pytest.approx(1.25, rel=1e-5) and not prop.mismatched
    there = rt.to_model(take, prop, SKEL.n_joints)
    np.testing.assert_allclose(there, model, atol=1e-3)
    np.testing.assert_array_equal(there[..., 65], take[..., 65])  # rotational velocity unchanged
    np.testing.assert_allclose(rt.from_model(there, prop, SKEL.n_joints), take, atol=1e-4)


def test_hidden_joints_do_not_enter_the_fit():
    model = _clips()
    ref = rt.bone_lengths_cm(model, None, SKEL)
    take = model.copy()
    hidden = np.zeros(take.shape[:2] + (21,), dtype=bool)
    hidden[:, :, 18:21] = True
    take[..., 18 * 3 : 21 * 3] = 1e6  # garbage where hidden: never read
    prop = rt.fit(take, hidden, SKEL, ref, same_skeleton=False)
    assert prop.scale == pytest.approx(1.0, abs=1e-6)
    assert np.isnan(prop.take_bone_cm[[i for i, (_, c) in enumerate(SKEL.bones) if c in (18, 19, 20)]]).all()


def test_own_skeleton_near_scale_one_is_left_alone_and_a_far_one_is_refused():
    model = _clips()
    ref = rt.bone_lengths_cm(model, None, SKEL)
    near = model.copy()
    near[..., :63] *= 1.01
    prop = rt.fit(near, None, SKEL, ref, same_skeleton=True)
    assert prop.identity and np.array_equal(rt.to_model(near, prop, 21), near)
    assert not rt.fit(near, None, SKEL, ref, same_skeleton=False).identity
    odd = model.copy()
    pose = odd[..., :63].reshape(*odd.shape[:2], 21, 3)
    pose[:, :, 20] = pose[:, :, 19] + 3.0 * (pose[:, :, 20] - pose[:, :, 19])  # a hand bone 3x too long
    prop = rt.fit(odd, None, SKEL, ref, same_skeleton=False)
    assert "Hand_R" in prop.mismatched
    with pytest.raises(GraphMoGlowError, match="Hand_R.*too far"):
        rt.check(prop, "take.bvh")


def test_a_take_with_no_observed_bone_is_an_error():
    model = _clips()
    ref = rt.bone_lengths_cm(model, None, SKEL)
    with pytest.raises(GraphMoGlowError, match="no bone"):
        rt.fit(model, np.ones(model.shape[:2] + (21,), dtype=bool), SKEL, ref, same_skeleton=False)


# -- another skeleton: the per-bone map ---------------------------------------------------
def _other_skeleton(model: np.ndarray):
    """A take of a made-up skeleton from model-space clips: hips 1.8x further out and turned 25
    degrees down, every other bone 0.9x, the floor 50 cm lower -- built with the inverse map."""
    mean = model[..., :63].reshape(-1, 21, 3).mean(0)
    ref = rt.bone_lengths_cm(model, None, SKEL)
    names = [SKEL.names[c] for _, c in SKEL.bones]
    take_len = np.where(np.isin(names, ["UpperLeg_L", "UpperLeg_R"]), 1.8, 0.9) * ref
    rot = np.repeat(np.eye(3)[None], len(names), axis=0)
    a = np.radians(25.0)
    for side, b in ((1.0, names.index("UpperLeg_L")), (-1.0, names.index("UpperLeg_R"))):
        rot[b] = [[np.cos(a), -side * np.sin(a), 0.0], [side * np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
    true = rt.BoneMap(1.0 / 0.9, take_len, ref, rot, names, lift_cm=50.0)
    everything_but_root = np.ones(model.shape[:2] + (21,), bool)
    everything_but_root[..., 0] = False
    rigid = rt.BoneMap(1.0, ref, ref, np.repeat(np.eye(3)[None], len(names), axis=0), names)
    model[:] = rt.bones_from_model(model, model, everything_but_root, SKEL, rigid)  # rigid bones, as a skeleton has
    take = model.copy()
    take[..., 1] = (model[..., 1] - 50.0) * 0.9  # the root: smaller, on a floor 50 cm lower
    take = rt.bones_from_model(model, take, everything_but_root, SKEL, true)
    take[..., 63:65] = model[..., 63:65] * 0.9
    return take, ref, mean


def test_another_skeleton_comes_to_the_model_and_its_fill_goes_back():
    model = _clips()
    take, ref, mean = _other_skeleton(model)
    none = np.zeros(model.shape[:2] + (21,), bool)
    bm = rt.fit_bones(take, none, SKEL, ref, mean)
    there = rt.bones_to_model(take, none, SKEL, bm)
    pose = there[..., :63].reshape(*there.shape[:2], 21, 3)
    lengths = np.stack([np.linalg.norm(pose[..., c, :] - pose[..., p, :], axis=-1) for p, c in SKEL.bones], -1)
    np.testing.assert_allclose(lengths, np.broadcast_to(ref, lengths.shape), rtol=1e-4)  # every bone at the model's length
    assert np.abs(there - model)[..., :63].max() < 0.3  # the made-up conventions undone (the floor: to 0.2 cm)
    np.testing.assert_allclose(there[..., 63:65], model[..., 63:65], rtol=0.05, atol=0.05)
    assert 20.0 < bm.align_deg[[bm.bone_names.index("UpperLeg_L")]][0] < 30.0
    # a fill of the right arm goes back at the take's lengths, along the fill's directions
    hidden = none.copy()
    hidden[:, 5:12, 18:21] = True
    back = rt.bones_from_model(there, take, hidden, SKEL, bm)
    np.testing.assert_array_equal(back[~np.repeat(hidden, 3, -1).any(-1)][..., :63],
                                  take[~np.repeat(hidden, 3, -1).any(-1)][..., :63])
    np.testing.assert_array_equal(back[..., 63:], take[..., 63:])
    assert np.abs(back - take)[..., :63].max() < 0.05


def test_an_observed_joint_below_a_hidden_one_hangs_from_its_observed_ancestor():
    model = _clips()
    take, ref, mean = _other_skeleton(model)
    hidden = np.zeros(model.shape[:2] + (21,), bool)
    hidden[..., 19] = True  # the right elbow hidden, the wrist observed
    bm = rt.fit_bones(take, hidden, SKEL, ref, mean)
    there = rt.bones_to_model(take, hidden, SKEL, bm)
    pose = there[..., :63].reshape(*there.shape[:2], 21, 3)
    assert np.isnan(pose[..., 19, :]).all() and np.isfinite(pose[..., 20, :]).all()
    assert np.abs(pose[..., 20, :] - model[..., :63].reshape(pose.shape)[..., 20, :]).max() < 3.0


def test_a_skeleton_too_far_is_refused_naming_the_bone_or_joint():
    model = _clips()
    take, ref, mean = _other_skeleton(model)
    none = np.zeros(model.shape[:2] + (21,), bool)
    bm = rt.fit_bones(take, none, SKEL, ref, mean)
    rt.check_bones(bm, "take.bvh")  # 25 degrees: accepted
    bm.rotations[SKEL.names.index("Neck") - 1] = np.diag([1.0, -1.0, -1.0])  # a neck turned upside down
    with pytest.raises(GraphMoGlowError, match="take.bvh: bone Neck points 180 degrees"):
        rt.check_bones(bm, "take.bvh")
    std = np.full(66, 0.5)
    flat_mean = np.concatenate([mean.reshape(-1), np.zeros(3)])
    with pytest.raises(GraphMoGlowError, match="lies .* standard deviations"):
        rt.check_typical(take, none, flat_mean, std, SKEL, "take.bvh")
    assert rt.check_typical(model, none, flat_mean, np.full(66, 1e3), SKEL, "take.bvh") < 1.0
