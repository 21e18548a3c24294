"""``style_gaussian``: the mixture of joint Gaussians picks the style a take was drawn from, its
likelihoods are the exact marginals, and it travels as arrays."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.reconstruction.baselines import JointGaussianFiller, StyleGaussianFiller, clip_groups
from graphmoglow.reconstruction.baselines.mixture import cluster_clips
from graphmoglow.reconstruction.starts import baseline_from_arrays, fit_baseline

M = 4
D = 3 * M + 3


def styled_clips(rng: np.random.Generator, n: int, t: int, style: int) -> list[np.ndarray]:
    """Clips of one style: an AR(1) pose process whose joints move against each other by a
    style-specific mixing (style 0 and 1 differ only in how the joints couple)."""
    mix = np.eye(3 * M) + (0.8 if style else -0.8) * np.roll(np.eye(3 * M), 3, axis=1)
    out = []
    for _ in range(n):
        z = np.zeros((t, 3 * M))
        for i in range(1, t):
            z[i] = 0.9 * z[i - 1] + rng.normal(size=3 * M)
        out.append(np.concatenate([10 + 3 * z @ mix.T, rng.normal(size=(t, 3))], axis=1))
    return out


def small_filler(**kw) -> StyleGaussianFiller:
    """Bandai's chosen margin and floor are in its own units: these synthetic clips pick by likelihood alone."""
    kw = {"margin": 0.0, "floor": -np.inf, "base_half_width": 2, **kw}
    return StyleGaussianFiller(half_width=2, ridge_cm2=1e-3, **kw)


def test_clip_groups_read_the_style_from_bandai_names():
    assert clip_groups(["dataset-2_walk-turn-left_elderly_012", "dataset-2_run_active_001", "other"]) == \
        ["elderly", "active", None]


def test_without_names_or_windows_for_two_groups_it_is_the_joint_gaussian(rng):
    train = styled_clips(rng, 4, 40, 0) + styled_clips(rng, 4, 40, 1)  # 128 windows of 300 coordinates
    clips = np.stack(styled_clips(rng, 3, 20, 1))
    mask = np.zeros((3, 20, M), bool)
    mask[:, 5:12, :2] = True
    joint = fit_baseline("joint_gaussian", train)
    style = fit_baseline("style_gaussian", train)
    assert style.groups == [] and len(style.components) == 1
    assert np.allclose(style.fill(clips, mask), joint.fill(clips, mask), atol=1e-9)


def test_each_take_is_filled_by_its_own_style(rng):
    train = styled_clips(rng, 6, 60, 0) + styled_clips(rng, 6, 60, 1)
    names = [f"d_walk_{s}_{i:03d}" for s in ("a", "b") for i in range(6)]
    filler = small_filler().fit(train, names=names)
    assert filler.groups == ["a", "b"]
    truth = np.stack(styled_clips(rng, 3, 24, 0) + styled_clips(rng, 3, 24, 1))
    mask = np.zeros((6, 24, M), bool)
    mask[:, 8:16, 1:3] = True
    filled = filler.fill(truth, mask)
    assert filler.last_choice.tolist() == [1, 1, 1, 2, 2, 2]
    err = lambda f: np.linalg.norm((f - truth)[..., : 3 * M].reshape(6, 24, M, 3), axis=-1)[mask].mean()
    assert err(filled) < 0.9 * err(filler.components[0].fill(truth, mask))
    # a margin no style can win by, or a floor no take reaches, keeps the joint Gaussian of all clips
    ll, n_obs = filler.log_likelihoods(truth, mask)
    for strict in (small_filler(margin=1e6), small_filler(floor=float((ll.max(axis=1) / n_obs).max()) + 1e-9)):
        strict.fit(train, names=names)
        assert np.allclose(strict.fill(truth, mask), strict.components[0].fill(truth, mask))
        assert (strict.last_choice == 0).all()
    lenient = small_filler(floor=float((ll.max(axis=1) / n_obs).min()) - 1e-9).fit(train, names=names)
    lenient.fill(truth, mask)
    assert lenient.last_choice.tolist() == [1, 1, 1, 2, 2, 2]


def test_clusters_find_unnamed_styles(rng):
    train = styled_clips(rng, 8, 60, 0) + styled_clips(rng, 8, 60, 1)
    truth = np.repeat([0, 1], 8)
    found = cluster_clips(train, 2, half_width=2, ridge_cm2=1e-3)
    assert sorted(np.bincount(found).tolist()) == [8, 8]
    assert (found == truth).all() or (found == 1 - truth).all()
    assert (cluster_clips(train, 2, half_width=2, ridge_cm2=1e-3) == found).all()  # the seed fixes it
    # a group of 2 windows of 60 frames each cannot make a covariance: it is emptied, and the rest renumbered
    short = cluster_clips(train[:3] + [c[:5] for c in train[3:]], 4, half_width=2, ridge_cm2=1e-3)
    assert set(short.tolist()) == set(range(short.max() + 1))
    # the mixture clusters where no name gives a group, or where it is told not to read names
    names = [f"take{i}" for i in range(16)]
    for filler in (small_filler(clusters=2).fit(train, names=names),
                   small_filler(clusters=2, pattern=None).fit(train, names=[f"d_walk_z_{i:03d}" for i in range(16)])):
        assert filler.groups == ["cluster1", "cluster2"] and len(filler.components) == 3
        clips = np.stack(styled_clips(rng, 3, 24, 0) + styled_clips(rng, 3, 24, 1))
        mask = np.zeros((6, 24, M), bool)
        mask[:, 8:16, 1:3] = True
        filler.fill(clips, mask)
        own = 1 + found[[0, 8]]  # each style's cluster component
        assert filler.last_choice.tolist() == [own[0]] * 3 + [own[1]] * 3
    assert small_filler(clusters=0).fit(train, names=names).groups == []
    assert small_filler(clusters=9).fit(train[:2], names=names[:2]).groups == []  # 112 windows: under 2 per coordinate for 2


@pytest.mark.parametrize("t_len,base", [(12, 2), (3, 2), (12, 4)])
def test_log_likelihoods_are_the_exact_marginals_of_window_chunks(rng, t_len, base):
    train = styled_clips(rng, 3, 300, 0) + styled_clips(rng, 3, 300, 1)  # every window well conditioned (pose only)
    filler = small_filler(base_half_width=base, controls=False).fit(train, names=["x_a_1", "x_a_2", "x_a_3", "x_b_1", "x_b_2", "x_b_3"])
    assert [c.half_width for c in filler.components] == [base, 2, 2]
    clips = np.stack(styled_clips(rng, 2, t_len, 0))
    mask = rng.random((2, t_len, M)) < 0.3
    ll, n_obs = filler.log_likelihoods(clips, mask)
    # the groups' windows of 5 frames: chunks 0-4, 5-9 and 7-11 (the last ends at the take's end),
    # scored under component 0's marginal of 5 frames of its own (wider) window; 3 frames: one chunk
    chunks = [(0, 5), (5, 10), (7, 12)] if t_len == 12 else [(0, 3)]
    exact, count = np.zeros_like(ll), np.zeros(2)
    for k, comp in enumerate(filler.components):
        mean, cov = comp.window_stats(comp.half_width)
        cov = cov + comp.ridge_cm2 * np.eye(len(cov))
        for i in range(2):
            for a, b in chunks:
                obs = ~np.repeat(mask[i, a:b], 3, axis=-1).ravel()
                x = clips[i, a:b, : 3 * M].ravel()
                sub = np.arange(len(obs))
                exact[i, k] += scipy.stats.multivariate_normal(mean[sub][obs], cov[np.ix_(sub, sub)][np.ix_(obs, obs)]).logpdf(x[obs])
                count[i] += obs.sum() if k == 0 else 0
    assert n_obs.tolist() == count.tolist()
    # equal up to -1/2 log 2 pi per observed coordinate, which the scores leave out
    assert np.allclose(ll - exact, (n_obs / 2 * np.log(2 * np.pi))[:, None], rtol=0, atol=1e-6)


def test_precisions_are_the_filling_components(rng):
    train = styled_clips(rng, 4, 50, 0) + styled_clips(rng, 4, 50, 1)
    names = [f"d_run_{s}_{i}" for s in ("a", "b") for i in range(4)]
    filler = small_filler().fit(train, names=names)
    clips = np.stack(styled_clips(rng, 2, 16, 1) + styled_clips(rng, 2, 16, 0))
    mask = np.zeros((4, 16, M), bool)
    mask[:, 4:10, 0] = True
    filled, take = filler.fill_as(clips, mask, "take")
    _, frame = filler.fill_as(clips, mask, "frame")
    for i, k in enumerate(filler.last_choice):
        own_fill, own_take = filler.components[k].fill_as(clips[i : i + 1], mask[i : i + 1], "take")
        _, own_frame = filler.components[k].fill_as(clips[i : i + 1], mask[i : i + 1], "frame")
        assert np.allclose(filled[i], own_fill[0])
        assert np.allclose(take.matrices[i].toarray(), own_take.matrices[0].toarray())
        for t in range(16):
            g, g_own = frame.group[i, t], own_frame.group[0, t]
            assert (g < 0) == (g_own < 0)
            if g >= 0:
                assert np.allclose(frame.blocks[g], own_frame.blocks[g_own])


def test_it_travels_as_arrays_and_rejects_damaged_ones(rng):
    train = styled_clips(rng, 3, 40, 0) + styled_clips(rng, 3, 40, 1)
    filler = small_filler(margin=0.01, floor=-3.0, base_half_width=3).fit(train, names=["q_a_1", "q_a_2", "q_a_3", "q_b_1", "q_b_2", "q_b_3"])
    clips = np.stack(styled_clips(rng, 2, 16, 1))
    mask = np.zeros((2, 16, M), bool)
    mask[:, 3:9, 2:] = True
    arrays = filler.to_arrays()
    back = baseline_from_arrays("style_gaussian", arrays)
    assert back.groups == ["a", "b"] and (back.margin, back.floor, back.half_width) == (0.01, -3.0, 2)
    assert back.base_half_width == 3  # component 0 on a wider window than the groups
    assert np.allclose(back.fill(clips, mask), filler.fill(clips, mask), atol=1e-9)
    with pytest.raises(GraphMoGlowError, match="component 2"):
        baseline_from_arrays("style_gaussian", {k: v for k, v in arrays.items() if not k.startswith("c2.")})
    with pytest.raises(GraphMoGlowError, match="incomplete"):
        baseline_from_arrays("style_gaussian", {k: v for k, v in arrays.items() if k != "groups"})
    with pytest.raises(GraphMoGlowError, match="clip names"):
        small_filler().fit(train, names=["a_b_1"])
    with pytest.raises(GraphMoGlowError, match="fitted"):
        StyleGaussianFiller().fill(clips, mask)
    assert isinstance(back.components[0], JointGaussianFiller)
