"""World positions <-> features (graphmoglow.features): from_world, round trips, augmentation."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import BANDAI, needs_shared
from graphmoglow import features as F
from graphmoglow import skeleton as S
from graphmoglow.io.bvh import read_bvh
from bvh_fixtures import walker

SKEL = S.BANDAI21


def _world(frames: int = 81, **kw) -> np.ndarray:
    m = walker(frames=frames, **kw)
    keep = [m.names.index(n) for n in SKEL.names]
    return m.world_positions()[:, keep]


def test_across_pairs_are_hips_and_shoulders():
    for skel in S.PRESETS.values():
        assert F.across_pairs(skel) == [(1, 5), (13, 17)]


def test_from_world_roundtrip_and_shapes():
    w = _world(81, turn_deg=2.0)
    x, origin = F.from_world(w, SKEL, fps=30.0)
    assert x.shape == (80, 66) and origin.shape == (3,)
    np.testing.assert_allclose(F.to_world(x, origin), w[:-1], atol=1e-9)
    # float32 storage costs at most a few micrometres.
    assert np.abs(F.to_world(x.astype(np.float32), origin) - w[:-1]).max() < 1e-3


def test_root_on_ground_and_facing_frame():
    # A body standing still at (10, z=-5) turned to face world +x: theta = +pi/2.
    w = _world(3, speed=0.0, turn_deg=0.0)
    w = F.rotate_y(w, np.full(w.shape[:2], np.pi / 2))
    w[..., 0] += 10.0
    w[..., 2] -= 5.0
    x, origin = F.from_world(w, SKEL, sigma_s=0.0)
    assert origin[2] == pytest.approx(np.pi / 2, abs=0.2)  # pelvis swing tilts the heading a little
    pose, control = F.split(x)
    np.testing.assert_allclose(pose[:, 0, [0, 2]], 0.0, atol=1e-9)  # hips above the root
    np.testing.assert_allclose(pose[:, :, 1], w[:-1, :, 1], atol=1e-12)  # heights unchanged
    assert (pose[:, 1, 0] > 0).all()  # left hip on the local +x (character's left)


def test_controls_of_straight_walk():
    w = _world(41, speed=4.0, turn_deg=0.0)
    x, _ = F.from_world(w, SKEL, fps=30.0, sigma_s=1.0)
    _, control = F.split(x)
    # 4 cm/frame forward along +z plus a sideways sway of 2 sin(step) cm: mean forward 4.
    assert control[:, F.FORWARD].mean() == pytest.approx(4.0, abs=0.2)
    assert abs(control[:, F.SIDEWAYS].mean()) < 0.2
    assert np.abs(control[:, F.ROTATIONAL]).max() < 0.02


def test_turning_left_is_positive_rotation():
    x, _ = F.from_world(_world(121, turn_deg=1.0), SKEL, fps=30.0)
    assert F.split(x)[1][10:-10, F.ROTATIONAL].mean() == pytest.approx(np.radians(1.0), rel=0.1)


def test_mirror_is_an_involution_and_reverse_one_but_the_last_control(rng):
    x = rng.normal(size=(3, 50, 66))
    np.testing.assert_allclose(F.mirror(F.mirror(x, SKEL), SKEL), x, atol=0)
    rr = F.reverse(F.reverse(x))
    np.testing.assert_allclose(rr[..., :-1, :], x[..., :-1, :], atol=1e-12)
    np.testing.assert_allclose(rr[..., -1, :63], x[..., -1, :63], atol=0)
    # The last control of a clip is the step after it, which a reversed clip cannot know;
    # it comes back as its constant-velocity estimate, the control of the frame before.
    np.testing.assert_allclose(rr[..., -1, 63:], x[..., -2, 63:], atol=1e-12)


def test_every_reversed_control_is_the_true_inverse_step():
    # A clip cut from a longer one, reversed with the step into its first frame (`before`):
    # integrating the reversed clip *and one frame more* (the frame before the clip) must give
    # the reversed trajectory, so the last reversed control is checked too.
    x, _ = F.from_world(_world(61, turn_deg=1.5), SKEL, fps=30.0)
    a = F.to_world(x)
    pos, theta = F.integrate_root(F.split(x)[1])
    end = np.array([pos[-1, 0], pos[-1, 1], theta[-1]])
    rev = F.reverse(x[1:], before=F.split(x[0])[1])
    plus_one = np.concatenate([rev, x[:1]])  # the pose of frame 0 after the reversed clip
    np.testing.assert_allclose(F.to_world(plus_one, end), a[::-1], atol=1e-9)
    # Without `before` the last step is estimated from the first control, not the far end.
    est = F.reverse(x[1:])
    np.testing.assert_allclose(est[-1, 63:], F.invert_control(x[1, 63:]), atol=1e-12)


def test_mirrored_clip_integrates_to_mirror_image():
    x, _ = F.from_world(_world(61, turn_deg=1.5), SKEL, fps=30.0)
    a = F.to_world(x)
    b = F.to_world(F.mirror(x, SKEL))
    expect = a[:, SKEL.mirror_permutation()].copy()
    expect[..., 0] *= -1
    np.testing.assert_allclose(b, expect, atol=1e-9)


def test_reversed_clip_integrates_to_reversed_trajectory():
    x, _ = F.from_world(_world(61, turn_deg=1.5), SKEL, fps=30.0)
    a = F.to_world(x)
    pos, theta = F.integrate_root(F.split(x)[1])
    end = np.array([pos[-1, 0], pos[-1, 1], theta[-1]])
    np.testing.assert_allclose(F.to_world(F.reverse(x), end), a[::-1], atol=1e-9)


@needs_shared(BANDAI)
def test_real_clip_roundtrip_under_0p1_cm():
    path = sorted(BANDAI.glob("*turn-left*.bvh"))[0]
    m = read_bvh(path)
    skel = S.resolve("auto", m.names)
    w = m.world_positions(fps=20.0)[:, [m.names.index(n) for n in skel.names]]
    x, origin = F.from_world(w, skel)
    err = np.linalg.norm(F.to_world(x.astype(np.float32), origin) - w[:-1], axis=-1).max()
    assert err < 0.1
    assert F.split(x)[1][:, F.ROTATIONAL].mean() > 0  # a left turn
