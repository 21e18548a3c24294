"""Footstep analysis and foot skating on synthetic walks whose answers are known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.features import join
from graphmoglow.metrics import foot_skating, footstep_analysis, footsteps_both, heel_speed
from graphmoglow.skeleton import BANDAI21

SK = BANDAI21
FPS = 20.0
ROOT_SPEED = 5.0  # cm/frame forward


def walk(speed_patterns: list[np.ndarray], heel_height: list[np.ndarray] | None = None) -> np.ndarray:
    """Feature clip (T, D) whose heels move forward in world space with the given speeds.

    `speed_patterns[h]` is the world horizontal speed (cm/s) of heel h over each of the T - 1
    frame intervals.  The root walks forward at ROOT_SPEED cm/frame, so a planted heel moves
    backwards in the root frame: the analysis must integrate the controls to see it still.
    """
    n = len(speed_patterns[0]) + 1
    pose = np.zeros((n, SK.n_joints, 3))
    pose[:, :, 1] = 50.0  # every joint 50 cm up, arbitrary
    root_z = ROOT_SPEED * np.arange(n)
    for h, (joint, speed) in enumerate(zip(SK.heels, speed_patterns)):
        world_z = np.concatenate([[0.0], np.cumsum(speed / FPS)])
        pose[:, joint, 0] = 10.0 * (1 if h == 0 else -1)
        pose[:, joint, 2] = world_z - root_z
        pose[:, joint, 1] = 8.0 if heel_height is None else heel_height[h]
    control = np.zeros((n, 3))
    control[:, 1] = ROOT_SPEED
    return join(pose, control)


def gait(stance: int, swing: int, cycles: int, v_swing: float = 100.0, offset: int = 0) -> np.ndarray:
    """Speeds: `cycles` stances of `stance` zero samples, each followed by `swing` samples at v_swing."""
    one = np.concatenate([np.zeros(stance), np.full(swing, v_swing)])
    return np.roll(np.tile(one, cycles), offset)


def test_footstep_heel_speed_is_world_speed():
    clip = walk([gait(4, 3, 5), gait(4, 3, 5, offset=3)])
    speed = heel_speed(clip, SK, FPS)
    assert speed.shape == (35, 2)
    np.testing.assert_allclose(speed[:, 0], gait(4, 3, 5), atol=1e-9)
    np.testing.assert_allclose(speed[:, 1], gait(4, 3, 5, offset=3), atol=1e-9)


def test_footstep_curve_counts_known_walk():
    # Two sequences, each heel: 5 stances of 4 still samples separated by 3 swing samples.
    clips = np.stack([walk([gait(4, 3, 5), gait(4, 3, 5)]), walk([gait(4, 3, 5), gait(4, 3, 5)])])
    res = footstep_analysis(clips, SK, FPS, definition="moglow")
    # 0 cm/s: nothing is strictly below it; up to 100 cm/s: the 5 stances of each heel;
    # above the swing speed: the whole clip is one run per heel.
    assert res.count[0] == 0
    assert np.all(res.count[1:101] == 10)
    assert np.all(res.count[101:] == 2)
    assert res.f_est == 10
    assert res.v_tol_95 == 1.0
    assert res.step_mean_s == pytest.approx(4 / FPS)
    assert res.step_std_s == pytest.approx(0.0)
    assert res.n_sequences == 2
    d = res.to_dict()
    assert set(d) >= {"f_est", "v_tol_95", "step_mean_s", "step_std_s", "curve"}
    assert len(d["curve"]["v_tol"]) == len(d["curve"]["count"]) == 301


def test_footstep_mean_curve_over_unequal_sequences():
    a = walk([gait(4, 3, 5), gait(4, 3, 5)])  # 10 steps
    b = walk([gait(6, 4, 2), gait(6, 4, 2)])  # 4 steps, different length and duration
    res = footstep_analysis([a, b], SK, FPS, v_tols=np.arange(0, 150, 5.0))
    assert res.f_est == pytest.approx(7.0)  # mean of 10 and 4: the max of the mean curve
    durations = np.array([4] * 10 + [6] * 4) / FPS
    assert res.step_mean_s == pytest.approx(durations.mean())
    assert res.step_std_s == pytest.approx(durations.std())


def test_footstep_v_tol_95_moves_with_sliding():
    # Sliding stance at 30 cm/s instead of 0: the steps appear only above 30 cm/s.
    slide = gait(4, 3, 5) + 30.0
    res = footstep_analysis(walk([slide, slide]), SK, FPS)
    assert res.count[30] == 0 and res.count[31] == 10
    assert res.v_tol_95 == 31.0


def test_footstep_jitter_doubles_moglow_but_not_robust():
    # A one-sample 5 cm/s wobble in the middle of every 6-sample stance.
    one = np.array([0, 0, 0, 5.0, 0, 0, 100, 100, 100])
    jit = np.tile(one, 5)
    both = footsteps_both(walk([jit, jit]), SK, FPS)
    raw, robust = both["moglow"], both["robust"]
    assert raw.count[3] == 20 and raw.count[10] == 10  # doubled at low tolerance
    assert raw.f_est == 20 and raw.v_tol_95 == 1.0
    assert raw.step_mean_s == pytest.approx((3 + 2) / 2 / FPS)
    assert np.all(robust.count[1:101] == 10)
    assert robust.f_est == 10 and robust.v_tol_95 == 1.0
    assert robust.step_mean_s == pytest.approx(6 / FPS)


def test_footstep_robust_ignores_single_slow_swing_sample():
    # One isolated slow sample inside every swing: a spurious "step" for the raw definition.
    one = np.array([0, 0, 0, 0, 100, 100, 3.0, 100, 100, 100])
    pat = np.tile(one, 4)
    both = footsteps_both(walk([pat, pat]), SK, FPS, v_tols=np.arange(0, 50.0))
    assert both["moglow"].count[10] == 16
    assert both["robust"].count[10] == 8


def test_footstep_no_steps_and_bad_input():
    fast = np.full(30, 200.0)
    res = footstep_analysis(walk([fast, fast]), SK, FPS, v_tols=np.arange(0, 100.0))
    assert res.f_est == 0 and res.v_tol_95 is None and res.step_mean_s is None
    with pytest.raises(GraphMoGlowError):
        footstep_analysis(walk([fast, fast]), SK, FPS, definition="nope")
    with pytest.raises(GraphMoGlowError):
        footstep_analysis(walk([fast, fast]), SK, FPS, v_tols=[3, 2, 1])
    with pytest.raises(GraphMoGlowError):
        footstep_analysis(np.zeros((2, 3, 4, 5)), SK, FPS)


def test_footstep_foot_skating_contact_speed():
    # Heel 0 planted low (8 cm) with a 10 cm/s slide while low, lifted to 30 cm while swinging.
    stance, swing = 4, 3
    speed0 = np.tile(np.concatenate([np.full(stance, 10.0), np.full(swing, 100.0)]), 5)
    h0 = np.tile(np.concatenate([np.full(stance + 1, 8.0), np.full(swing - 1, 30.0)]), 5)
    h0 = np.concatenate([h0, [8.0]])
    speed1 = np.tile(np.concatenate([np.full(stance, 40.0), np.full(swing, 100.0)]), 5)
    clip = walk([speed0, speed1], heel_height=[h0, h0])
    sk = foot_skating(clip, SK, FPS, contact_cm=3.0, slide_cm_s=20.0)
    # contact intervals: both ends low = the 4 stance samples of each cycle, for each heel
    assert sk["mean_speed_cm_s"] == pytest.approx((10.0 + 40.0) / 2)
    assert sk["sliding_fraction"] == pytest.approx(0.5)
    assert sk["contact_fraction"] == pytest.approx(4 / 7)


# --- the ground-truth row on the prepared Bandai test set (REFERENCE_NOTES: about 10.5-11.7
# footsteps per 100-frame sequence, v_tol95 near 9 cm/s, steps 0.24 +- 0.15 s; 0.5 cm of noise
# doubles the raw count).  Uses the session fixture `bandai_prepared` (real data).


def test_footstep_bandai_ground_truth_and_noise(bandai_prepared):
    PREPARED = bandai_prepared
    z = np.load(PREPARED / "test.npz")
    starts = np.concatenate([[0], np.cumsum(z["clip_lengths"])[:-1]])
    seqs = np.stack([z["frames"][s : s + 100] for s, n in zip(starts, z["clip_lengths"]) if n >= 100])
    clean = footsteps_both(seqs, SK, FPS)
    assert 10 < clean["moglow"].f_est < 13 and 5 <= clean["moglow"].v_tol_95 <= 15
    assert 0.18 < clean["moglow"].step_mean_s < 0.3
    noisy = seqs.copy()
    noisy[..., :-3] += np.random.default_rng(0).normal(0, 0.5, noisy[..., :-3].shape)
    jittered = footsteps_both(noisy, SK, FPS)
    assert jittered["moglow"].f_est > 1.6 * clean["moglow"].f_est  # the raw definition's fragility
    assert abs(jittered["robust"].f_est - clean["robust"].f_est) < 0.15 * clean["robust"].f_est
