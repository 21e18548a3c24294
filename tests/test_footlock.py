"""Foot lock: contacts, pinning, exact bone lengths, untouched joints, round trip, bad input.

The synthetic walker is built in world space (cm, 20 fps): the pelvis walks along +z at
100 cm/s, each heel alternates 12 stance frames on the floor (sliding forward at `slide`
cm/s) with 8 swing frames on a 15 cm arc, the knee is placed analytically with thigh = shin
= 42 cm, and the whole figure is turned and moved by a fixed yaw and offset so that the
root frames are not the world frame.  Features come from `features.from_world`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.features import from_world, integrate_root, split, to_world
from graphmoglow.footlock import (
    FootLockConfig,
    foot_lock,
    pin_targets,
    to_root_frames,
    two_bone_ik,
)
from graphmoglow.metrics import foot_skating
from graphmoglow.skeleton import BANDAI21

SK = BANDAI21
FPS = 20.0
PERIOD, STANCE = 20, 12
THIGH = SHIN = 42.0
LEGS = (1, 2, 3, 4), (5, 6, 7, 8)  # (hip, knee, heel, toe) per side; knee subtree = 2..4, 6..8
BELOW_HIPS = [2, 3, 4, 6, 7, 8]


def _knee(hip: np.ndarray, heel: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Knee (T, 3) with |knee - hip| = THIGH, |heel - knee| = SHIN, bent towards `forward`."""
    d = heel - hip
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / dist
    pole = forward - np.sum(forward * u, axis=-1, keepdims=True) * u
    pole /= np.linalg.norm(pole, axis=-1, keepdims=True)
    along = dist / 2  # equal bones
    return hip + along * u + np.sqrt(THIGH**2 - along**2) * pole


def walker_world(frames: int = 81, slide: float = 15.0, yaw: float = 0.6) -> np.ndarray:
    """World positions (frames, 21, 3) of the synthetic walker (see the module docstring)."""
    t = np.arange(frames, dtype=np.float64)
    body_z = 5.0 * t  # 100 cm/s
    world = np.zeros((frames, SK.n_joints, 3))
    world[:, 0] = np.stack([np.zeros_like(t), 80.0 + np.sin(2 * np.pi * t / 10), body_z], axis=-1)
    upper = {9: (0, 15, 0), 10: (0, 30, 0), 11: (0, 50, 0), 12: (0, 60, 3), 13: (8, 45, 0), 14: (18, 45, 0),
             15: (20, 20, 0), 16: (21, 0, 2), 17: (-8, 45, 0), 18: (-18, 45, 0), 19: (-20, 20, 0), 20: (-21, 0, 2)}
    for j, off in upper.items():
        world[:, j] = world[:, 0] + off
    forward = np.broadcast_to([0.0, 0.0, 1.0], (frames, 3))
    for side, (hip, knee, heel, toe) in enumerate(LEGS):
        x = 10.0 if side == 0 else -10.0
        world[:, hip] = world[:, 0] + (x, -5.0, 0.0)
        start = 0 if side == 0 else PERIOD // 2
        heel_z = np.empty(frames)
        heel_y = np.full(frames, 8.0)
        # stance k covers frames start + k*PERIOD - PERIOD .. + STANCE - 1, centred under the body
        for k in range(-1, frames // PERIOD + 2):
            a = start + k * PERIOD
            mid = a + (STANCE - 1) / 2
            stance = np.arange(a, a + STANCE)
            z = 5.0 * mid + slide / FPS * (stance - mid)
            inside = (stance >= 0) & (stance < frames)
            heel_z[stance[inside]] = z[inside]
            swing = np.arange(a + STANCE, a + PERIOD)
            u = (swing - (a + STANCE - 1)) / (PERIOD - STANCE + 1)
            z_next = 5.0 * (mid + PERIOD) - slide / FPS * (STANCE - 1) / 2
            s = u * u * (3 - 2 * u)
            zs = z[-1] + s * (z_next - z[-1])
            inside = (swing >= 0) & (swing < frames)
            heel_z[swing[inside]] = zs[inside]
            heel_y[swing[inside]] = 8.0 + 15.0 * np.sin(np.pi * u[inside])
        world[:, heel] = np.stack([np.full(frames, x), heel_y, heel_z], axis=-1)
        world[:, knee] = _knee(world[:, hip], world[:, heel], forward)
        world[:, toe] = world[:, heel] + (0.0, -6.0, 12.0)
    c, s = np.cos(yaw), np.sin(yaw)
    turned = world.copy()
    turned[..., 0] = c * world[..., 0] + s * world[..., 2] + 30.0
    turned[..., 2] = -s * world[..., 0] + c * world[..., 2] - 20.0
    return turned


def walker(slide: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """Features (1, 80, 66) float64 and origin (1, 3) of the walker."""
    feats, origin = from_world(walker_world(slide=slide), SK, FPS)
    return feats[None], origin[None]


def lengths(world: np.ndarray, pairs: list[tuple[int, int]]) -> np.ndarray:
    return np.stack([np.linalg.norm(world[..., a, :] - world[..., b, :], axis=-1) for a, b in pairs], axis=-1)


def contact_centres(contact: np.ndarray) -> list[int]:
    edges = np.diff(np.concatenate([[0], contact.astype(int), [0]]))
    return [(a + b - 1) // 2 for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]


def centre_speed(world: np.ndarray, joint: int, t: int) -> float:
    return float(np.linalg.norm(world[t + 1, joint, [0, 2]] - world[t - 1, joint, [0, 2]]) / 2 * FPS)


def test_footlock_root_frames_round_trip():
    clips, origin = walker()
    pose, control = split(clips[0])
    root, theta = integrate_root(control, origin[0])
    back = to_root_frames(to_world(clips[0], origin[0]), root, theta)
    np.testing.assert_allclose(back, pose, atol=1e-9, rtol=0)


def test_footlock_detects_stances_and_stops_the_sliding_heel():
    clips, origin = walker(slide=15.0)
    out, rep = foot_lock(clips, SK, FPS, origin=origin)
    before, after = to_world(clips[0], origin[0]), to_world(out[0], origin[0])
    for i, heel in enumerate(SK.heels):
        centres = contact_centres(rep.contacts[0, :, i])
        assert rep.n_contacts[0, i] == len(centres) >= 3
        inner = [c for c in centres if 0 < c < clips.shape[1] - 1]
        assert all(centre_speed(before, heel, c) > 10.0 for c in inner)  # it did slide
        assert all(centre_speed(after, heel, c) < 0.5 for c in inner)
        # every stance (12 frames) is one contact, give or take its edge frames
        runs = rep.contact_frames[0, i] / rep.n_contacts[0, i]
        assert 9 <= runs <= 14
    assert rep.unreachable_frames.sum() == 0
    assert np.all(rep.contact_speed_after_cm_s < 1e-6) and np.all(rep.contact_speed_before_cm_s > 10)
    assert foot_skating(out, SK, FPS)["mean_speed_cm_s"] < foot_skating(clips, SK, FPS)["mean_speed_cm_s"]


def test_footlock_keeps_bone_lengths_and_leaves_everything_else_alone():
    clips, origin = walker(slide=15.0)
    out, rep = foot_lock(clips, SK, FPS, origin=origin)
    before, after = to_world(clips[0], origin[0]), to_world(out[0], origin[0])
    bones = [(1, 2), (2, 3), (3, 4), (5, 6), (6, 7), (7, 8)]
    np.testing.assert_allclose(lengths(after, bones), lengths(before, bones), atol=1e-6, rtol=0)
    pose_in, control_in = split(clips)
    pose_out, control_out = split(out)
    others = [j for j in range(SK.n_joints) if j not in BELOW_HIPS]
    assert np.array_equal(pose_out[:, :, others], pose_in[:, :, others])
    assert np.array_equal(control_out, control_in)
    assert out.dtype == clips.dtype and out.shape == clips.shape
    assert rep.max_displacement_cm[0, BELOW_HIPS].max() > 1.0  # the legs did move
    assert np.all(rep.max_displacement_cm[0, others] == 0)
    # frames with no target weight are bit-identical, also in the legs
    edited = rep.edited_frames[0].sum()
    changed = np.any(pose_out != pose_in, axis=(2, 3))[0]
    assert 0 < changed.sum() <= edited


def test_footlock_changes_nothing_without_contact():
    clips, origin = walker(slide=150.0)  # stance heels move faster than hold_speed_cm_s
    out, rep = foot_lock(clips, SK, FPS, origin=origin)
    assert rep.contacts.sum() == 0 and rep.edited_frames.sum() == 0
    assert np.array_equal(out, clips)
    # contacts switched off on a walker that has them: bit for bit too
    sliding, o = walker(slide=15.0)
    off = FootLockConfig(speed_cm_s=0.0, hold_speed_cm_s=0.0)
    out, rep = foot_lock(sliding.astype(np.float32), SK, FPS, off, origin=o)
    assert rep.contacts.sum() == 0
    assert np.array_equal(out, sliding.astype(np.float32)) and out.dtype == np.float32


def test_footlock_result_does_not_depend_on_origin():
    clips, origin = walker()
    a, _ = foot_lock(clips, SK, FPS, origin=origin)
    b, _ = foot_lock(clips, SK, FPS)
    np.testing.assert_allclose(a, b, atol=1e-9, rtol=0)


def test_footlock_blend_has_no_pop():
    heel = np.zeros((30, 3))
    heel[:, 0] = np.arange(30.0)  # 1 cm/frame
    contact = np.zeros(30, dtype=bool)
    contact[10:20] = True
    for blend, bound in ((3, 0.36), (0, 1.0)):
        target, weight = pin_targets(heel, contact, blend)
        offset = target - heel
        assert np.all(target[10:20, 0] == 14.5) and np.all(weight[10:20] == 1)
        edge = abs(offset[19, 0])  # 4.5 cm: the pin's offset at the contact's last frame
        steps = np.abs(np.diff(offset[:, 0]))
        outside = np.r_[steps[:9], steps[19:]]  # changes between frames outside the contact
        assert abs(outside.max() - bound * edge) < 0.05 * edge
        assert np.all(weight[20 + blend :] == 0) and np.all(offset[20 + blend :] == 0)
    # the pinned height follows the free heel unless pin_height
    heel[:, 1] = np.linspace(0, 3, 30)
    target, _ = pin_targets(heel, contact, 3)
    assert np.array_equal(target[:, 1], heel[:, 1])
    target, _ = pin_targets(heel, contact, 3, pin_height=True)
    assert np.allclose(target[10:20, 1], heel[10:20, 1].mean())


def test_footlock_ik_reaches_keeps_plane_and_clamps():
    rng = np.random.default_rng(7)
    n = 200
    hip = rng.normal(size=(n, 3)) * 10
    knee = hip + rng.normal(size=(n, 3)) * 20
    heel = knee + rng.normal(size=(n, 3)) * 20
    a, b = np.linalg.norm(knee - hip, axis=-1), np.linalg.norm(heel - knee, axis=-1)
    reach = rng.uniform(0.3, 1.5, size=n) * (a + b)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    target = hip + reach[:, None] * direction
    forward = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    new_knee, new_heel, unreachable = two_bone_ik(hip, knee, heel, target, forward)
    np.testing.assert_allclose(np.linalg.norm(new_knee - hip, axis=-1), a, atol=1e-9, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(new_heel - new_knee, axis=-1), b, atol=1e-9, rtol=0)
    ok = (reach <= a + b) & (reach >= np.abs(a - b))
    assert np.array_equal(~ok, unreachable)
    np.testing.assert_allclose(new_heel[ok], target[ok], atol=1e-9, rtol=0)
    far = reach > a + b  # full extension along the hip-target direction
    np.testing.assert_allclose(new_heel[far], hip[far] + ((a + b)[:, None] * direction)[far], atol=1e-9, rtol=0)
    # the knee stays in the plane of hip, old knee and target, on the old knee's side
    normal = np.cross(knee - hip, target - hip)
    assert np.abs(np.sum(normal * (new_knee - hip), axis=-1)).max() < 1e-6 * np.abs(normal).max()
    u = direction
    side_old = (knee - hip) - np.sum((knee - hip) * u, axis=-1, keepdims=True) * u
    side_new = (new_knee - hip) - np.sum((new_knee - hip) * u, axis=-1, keepdims=True) * u
    assert np.all(np.sum(side_old * side_new, axis=-1)[ok] >= 0)
    # a target at the current heel leaves the leg as it is
    same_knee, same_heel, _ = two_bone_ik(hip, knee, heel, heel, forward)
    np.testing.assert_allclose(same_knee, knee, atol=1e-9, rtol=0)
    np.testing.assert_allclose(same_heel, heel, atol=1e-9, rtol=0)


def test_footlock_report_json():
    clips, origin = walker()
    _, rep = foot_lock(np.concatenate([clips, clips]), SK, FPS, origin=np.concatenate([origin, origin]))
    d = rep.to_dict()
    assert d["heels"] == ["Foot_L", "Foot_R"] and d["summary"]["sequences"] == 2
    assert d["summary"]["contacts"] == int(rep.n_contacts.sum()) > 0
    assert len(d["per_sequence"]["mean_displacement_cm"]) == 2
    assert d["config"]["speed_cm_s"] == FootLockConfig().speed_cm_s


def test_footlock_bad_input():
    clips, _ = walker()
    with pytest.raises(GraphMoGlowError, match="channels"):
        foot_lock(clips[..., :-3], SK, FPS)
    with pytest.raises(GraphMoGlowError, match="shape"):
        foot_lock(clips[0], SK, FPS)
    bad = clips.copy()
    bad[0, 5, 7] = np.nan
    with pytest.raises(GraphMoGlowError, match="NaN"):
        foot_lock(bad, SK, FPS)
    with pytest.raises(GraphMoGlowError, match="fps"):
        foot_lock(clips, SK, 0.0)
    with pytest.raises(GraphMoGlowError, match="origin"):
        foot_lock(clips, SK, FPS, origin=np.zeros((2, 3)))
    with pytest.raises(GraphMoGlowError, match="hold"):
        FootLockConfig(speed_cm_s=50.0, hold_speed_cm_s=40.0)
    with pytest.raises(GraphMoGlowError, match="min_frames"):
        FootLockConfig(min_frames=0)
    no_knee = replace(SK, heels=(1, 5))  # hip joints hang from the root: no knee-hip chain
    with pytest.raises(GraphMoGlowError, match="knee"):
        foot_lock(clips, no_knee, FPS)


# --- real motion (the session fixture `bandai_prepared`) ---------------------------------


def test_footlock_bandai_real_motion(bandai_prepared):
    from graphmoglow.data import load_prepared

    data = load_prepared(bandai_prepared)
    clips = [c[:60] for c in data.clips("val") if len(c) >= 60][:24]
    clips = np.stack(clips)  # float32, as prepared
    out, rep = foot_lock(clips, data.skeleton, data.fps)
    assert out.dtype == np.float32
    pose_in, control_in = split(clips)
    pose_out, control_out = split(out)
    others = [j for j in range(SK.n_joints) if j not in BELOW_HIPS]
    assert np.array_equal(pose_out[:, :, others], pose_in[:, :, others])
    assert np.array_equal(control_out, control_in)
    bones = [(1, 2), (2, 3), (5, 6), (6, 7)]
    np.testing.assert_allclose(lengths(to_world(out), bones), lengths(to_world(clips), bones), atol=1e-3, rtol=0)
    # real stance barely moves; what slid now stands
    assert rep.contacts.mean() > 0.2
    assert rep.mean_displacement_cm[:, BELOW_HIPS].mean() < 1.5
    assert np.nanmean(rep.contact_speed_after_cm_s) < 0.1 * np.nanmean(rep.contact_speed_before_cm_s)
    assert foot_skating(out, SK, data.fps)["mean_speed_cm_s"] < foot_skating(clips, SK, data.fps)["mean_speed_cm_s"]
