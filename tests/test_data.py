"""Windows, splits and statistics (graphmoglow.data)."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow import features as F
from graphmoglow import skeleton as S
from graphmoglow.data import (
    STD_FLOOR,
    SplitArrays,
    WindowDataset,
    WindowIndex,
    augmented_stats,
    split_clips,
    window_starts,
    window_stride,
)
from graphmoglow.errors import GraphMoGlowError


@pytest.mark.parametrize(
    "length, window, stride, starts",
    [(100, 80, 40, [0, 20]), (80, 80, 40, [0]), (79, 80, 40, []), (200, 80, 40, [0, 40, 80, 120]), (130, 80, 40, [0, 40, 50])],
)
def test_window_starts_cover_the_tail(length, window, stride, starts):
    assert window_starts(length, window, stride).tolist() == starts


def test_stride_and_bad_overlap():
    assert window_stride(80, 0.5) == 40 and window_stride(11, 0.99) == 1 and window_stride(40, 0.0) == 40
    with pytest.raises(GraphMoGlowError):
        window_stride(80, 1.0)


def test_window_index_and_lazy_dataset(rng):
    lengths = [100, 50, 130]
    frames = rng.normal(size=(sum(lengths), 9)).astype(np.float32)
    index = WindowIndex(lengths, 80, 0.5)
    assert len(index) == 2 + 0 + 3 and index.short_clips.tolist() == [1]
    assert [index[i] for i in range(len(index))] == [(0, 0), (0, 20), (2, 0), (2, 40), (2, 50)]
    ds = WindowDataset(frames, lengths, index)
    np.testing.assert_array_equal(ds[3], frames[150 + 40 : 150 + 120])
    assert ds.batch([0, 4]).shape == (2, 80, 9)
    arrays = SplitArrays.build(np.split(frames, [100, 150]), ["a", "b", "c"], np.zeros((3, 3)), 80, 0.5)
    np.testing.assert_array_equal(arrays.clips[3], ds[3])
    assert arrays.window_clip.tolist() == [0, 0, 2, 2, 2] and arrays.clip_names.tolist() == ["a", "b", "c"]


def test_splits_by_clip_seeded_with_holdout():
    names = [f"walk_{s}_{i:03d}.bvh" for s in ("normal", "elderly") for i in range(50)]
    a = split_clips(names, (0.8, 0.1, 0.1), seed=3)
    assert a == split_clips(names, (0.8, 0.1, 0.1), seed=3)
    assert a != split_clips(names, (0.8, 0.1, 0.1), seed=4)
    assert sorted(a["train"] + a["val"] + a["test"]) == list(range(100))
    assert (len(a["train"]), len(a["val"]), len(a["test"])) == (80, 10, 10)
    h = split_clips(names, (0.8, 0.1, 0.1), seed=3, holdout="*elderly*")
    elderly = set(range(50, 100))
    assert elderly <= set(h["test"]) and not elderly & set(h["train"] + h["val"])
    assert len(h["train"]) == 40


def test_augmented_stats_match_explicit_augmentation(rng):
    skel = S.EDINBURGH21
    w = rng.normal(loc=2.0, size=(7, 20, 66))
    w[..., 28] = 0.0  # height of a centre-line joint (9): untouched by mirror and reverse
    mean, std = augmented_stats(w, skel)
    aug = np.concatenate([w, F.mirror(w, skel), F.reverse(w), F.reverse(F.mirror(w, skel))])
    expect_std = aug.reshape(-1, 66).std(0)
    np.testing.assert_allclose(mean, aug.reshape(-1, 66).mean(0), atol=1e-12)
    np.testing.assert_allclose(std, np.maximum(expect_std, STD_FLOOR), atol=1e-12)
    assert std[28] == STD_FLOOR
    # Mirroring: centre-line joints' lateral coordinate and the sideways/rotational controls
    # become zero-mean; a left joint's mean lateral coordinate is minus its right partner's.
    np.testing.assert_allclose(mean[[0, 27, 30, 33, 36]], 0.0, atol=1e-12)
    for l, r in skel.pairs:
        assert mean[3 * l] == pytest.approx(-mean[3 * r], abs=1e-12)
    np.testing.assert_allclose(mean[[63, 65]], 0.0, atol=1e-12)


def test_no_training_window_is_an_error():
    with pytest.raises(GraphMoGlowError, match="window"):
        augmented_stats(np.zeros((0, 80, 66)), S.EDINBURGH21)


def test_training_reversal_uses_the_true_step_into_each_window(rng):
    # Every control of a time-reversed training window is the inverse of a real step of its
    # clip: frame k of the reversed window is clip frame a+W-1-k, and its control is the
    # inverse of the step (a+W-2-k) -> (a+W-1-k), down to the step (a-1) -> a for k = W-1.
    from types import SimpleNamespace

    from graphmoglow import features as F
    from graphmoglow.data import WindowDataset, WindowIndex, augment

    skel = S.BANDAI21
    lengths = [40, 16, 23]
    frames = rng.normal(size=(sum(lengths), skel.pose_dim + 3))
    window = 16
    ds = WindowDataset(frames, lengths, WindowIndex(lengths, window, 0.5))
    cfg = SimpleNamespace(seed=0, mirror=False, reverse=True, noise_cm=0.0)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    seen_reversed = 0
    for step in range(6):
        idx = np.arange(len(ds))
        out = augment(ds, idx, step, cfg, skel)
        for b, i in enumerate(idx):
            c, s = ds.index[int(i)]
            a = offsets[c] + s
            if np.array_equal(out[b], frames[a : a + window]):
                continue  # not reversed this step
            seen_reversed += 1
            if s == 0 and lengths[c] > window:
                a += 1  # a window at its clip's start moves one frame later
            pose, control = F.split(out[b])
            np.testing.assert_array_equal(pose, F.split(frames[a : a + window][::-1])[0])
            true_inverse = F.invert_control(F.split(frames[a - 1 : a + window - 1])[1])[::-1]
            if a == offsets[c]:  # the one-window clip: nothing before it, the last step estimated
                np.testing.assert_allclose(control[:-1], true_inverse[:-1], atol=1e-12)
            else:
                np.testing.assert_allclose(control, true_inverse, atol=1e-12)
    assert seen_reversed > 10


def test_time_scaled_windows_resample_the_clip(rng):
    """Speed augmentation: speed 1 is the window itself; another speed interpolates the clip's
    frames at s source frames per frame (controls times s), stays inside its clip, is lowered
    where the clip is too short, and `augment` with time_scale 0 keeps the old batches."""
    from types import SimpleNamespace

    from graphmoglow.batches import time_scaled
    from graphmoglow.data import WindowDataset, WindowIndex, augment

    skel = S.BANDAI21
    lengths = [60, 16, 25]
    frames = rng.normal(size=(sum(lengths), skel.pose_dim + 3))
    window = 16
    ds = WindowDataset(frames, lengths, WindowIndex(lengths, window, 0.5))
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    for i in range(len(ds)):
        np.testing.assert_array_equal(time_scaled(ds, i, 1.0), ds[i])
    c, s = ds.index[0]
    x = time_scaled(ds, 0, 1.5)  # clip 0, frames 0, 1.5, 3, ...
    src = frames[offsets[c] + s :]
    k = np.arange(window) * 1.5
    lo = np.floor(k).astype(int)
    f = (k - lo)[:, None]
    expect = src[lo] * (1 - f) + src[lo + 1] * f
    expect[:, -3:] *= 1.5
    np.testing.assert_allclose(x, expect, rtol=1e-6, atol=1e-6)
    one = [i for i in range(len(ds)) if ds.index[i][0] == 1][0]  # a clip of exactly one window
    np.testing.assert_allclose(time_scaled(ds, one, 1.3), ds[one], atol=1e-12)  # no room: speed 1
    cfg = SimpleNamespace(seed=0, mirror=True, reverse=True, noise_cm=0.0)
    idx = np.arange(len(ds))
    plain = augment(ds, idx, 2, cfg, skel)
    np.testing.assert_array_equal(augment(ds, idx, 2, SimpleNamespace(**vars(cfg), time_scale=0.0), skel), plain)
    fast = augment(ds, idx, 2, SimpleNamespace(**vars(cfg), time_scale=0.3), skel)
    assert fast.shape == plain.shape and np.isfinite(fast).all()
    changed = [not np.array_equal(a, b) for a, b in zip(fast, plain)]
    assert 0 < sum(changed) < len(ds)
