"""Bone-length analysis on skeletons built by forward kinematics with known bone lengths."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.features import join
from graphmoglow.metrics import bone_analysis, bone_lengths, reference_lengths
from graphmoglow.skeleton import BANDAI21

SK = BANDAI21
B = len(SK.bones)


def posed(rng: np.random.Generator, lengths: np.ndarray) -> np.ndarray:
    """Feature clips (N, T, D) whose bone b has length lengths[n, t, b], random directions."""
    n, t, _ = lengths.shape
    pose = np.zeros((n, t, SK.n_joints, 3))
    pose[..., 0, :] = rng.normal(0, 5, (n, t, 3))
    for b, (parent, child) in enumerate(SK.bones):
        u = rng.normal(size=(n, t, 3))
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        pose[..., child, :] = pose[..., parent, :] + lengths[..., b, None] * u
    return join(pose, rng.normal(size=(n, t, 3)))


def test_bone_lengths_recovered(rng):
    target = rng.uniform(5, 40, B)
    clips = posed(rng, np.broadcast_to(target, (3, 20, B)).copy())
    np.testing.assert_allclose(bone_lengths(clips[1], SK), np.broadcast_to(target, (20, B)), rtol=1e-9)
    np.testing.assert_allclose(reference_lengths(clips, SK), target, rtol=1e-9)
    res = bone_analysis(clips, SK, reference=clips)
    assert res["rmse_cm"] == pytest.approx(0.0, abs=1e-9)
    assert res["std_cm"] == pytest.approx(0.0, abs=1e-9)


def test_bone_constant_offset_gives_rmse_without_std(rng):
    target = rng.uniform(5, 40, B)
    ref = posed(rng, np.broadcast_to(target, (2, 10, B)).copy())
    gen = posed(rng, np.broadcast_to(target + 1.5, (4, 30, B)).copy())
    res = bone_analysis(gen, SK, reference=ref)
    assert res["rmse_cm"] == pytest.approx(1.5)
    assert res["std_cm"] == pytest.approx(0.0, abs=1e-9)
    assert res["max_abs_error_cm"] == pytest.approx(1.5)


def test_bone_flicker_of_one_bone(rng):
    # Bone 7 alternates +a / -a around its length every frame: squared error a^2 on 1 bone of B,
    # a std of a on that bone and 0 elsewhere.
    a = 2.0
    target = rng.uniform(5, 40, B)
    lengths = np.broadcast_to(target, (3, 40, B)).copy()
    lengths[:, :, 7] += a * np.where(np.arange(40) % 2, 1.0, -1.0)
    res = bone_analysis(posed(rng, lengths), SK, reference_length_cm=target)
    assert res["rmse_cm"] == pytest.approx(a / np.sqrt(B))
    assert res["std_cm"] == pytest.approx(a / B)
    assert res["var_cm2"] == pytest.approx(a**2 / B)
    child = SK.names[SK.bones[7][1]]
    assert res["per_bone_rmse_cm"][child] == pytest.approx(a)


def test_bone_unequal_sequences_and_errors(rng):
    target = rng.uniform(5, 40, B)
    seqs = [posed(rng, np.broadcast_to(target + d, (1, t, B)).copy())[0] for d, t in ((1.0, 10), (3.0, 30))]
    res = bone_analysis(seqs, SK, reference_length_cm=target)
    assert res["rmse_cm"] == pytest.approx(np.sqrt((10 * 1 + 30 * 9) / 40))
    with pytest.raises(GraphMoGlowError):
        bone_analysis(seqs, SK)  # no reference
    with pytest.raises(GraphMoGlowError):
        bone_analysis(np.zeros((1, 5, 12)), SK, reference_length_cm=target)  # 3 joints, not 21
