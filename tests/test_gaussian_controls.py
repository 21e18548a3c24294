"""The window Gaussians with the root's controls as always-observed coordinates (`controls`): the
same fill, precision and arrays as a Gaussian of one more joint that is never hidden, a better
fill where the controls tell the hidden pose, and the style mixture's scores unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.reconstruction.baselines import JointGaussianFiller, StyleGaussianFiller
from graphmoglow.reconstruction.baselines.gaussians import SpatioTemporalGaussianFiller
from graphmoglow.reconstruction.starts import baseline_from_arrays

M = 3
D = 3 * M + 3


def driven_clips(rng: np.random.Generator, n: int, t: int) -> list[np.ndarray]:
    """Clips whose controls are a smooth random walk that joint 1 follows (scaled), and whose
    other joints are AR(1) noise: the controls carry what joint 1 does."""
    out = []
    for _ in range(n):
        c = np.cumsum(rng.normal(size=(t, 3)), axis=0) * 0.3
        z = np.zeros((t, 3 * M))
        for i in range(1, t):
            z[i] = 0.8 * z[i - 1] + rng.normal(size=3 * M)
        z[:, 3:6] = 5 * c + 0.1 * rng.normal(size=(t, 3))
        out.append(np.concatenate([10 + z, c * [1.0, 20.0, 0.01]], axis=1))  # controls of unlike units
    return out


def widened(clips: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """The clips with the scaled controls as joint M + 1."""
    return np.concatenate([clips[..., : 3 * M], clips[..., 3 * M :] * scale, clips[..., 3 * M :]], axis=-1)


@pytest.mark.parametrize("cls", [JointGaussianFiller, SpatioTemporalGaussianFiller])
def test_controls_are_one_more_never_hidden_joint(rng, cls):
    train = driven_clips(rng, 6, 40)
    with_c = cls(2, 1e-3, controls=True).fit(train)
    scale = with_c.control_scale
    pose_sd = np.sqrt(np.concatenate(train)[:, :-3].var(axis=0).mean())
    assert np.allclose(np.concatenate(train)[:, -3:].std(axis=0) * scale, pose_sd)
    wide = cls(2, 1e-3, controls=False).fit([widened(c, scale) for c in train])
    clips = np.stack(driven_clips(rng, 2, 16))
    mask = np.zeros((2, 16, M), bool)
    mask[:, 4:11, 1] = True
    mask[0, 2, 2] = True
    wide_mask = np.concatenate([mask, np.zeros((2, 16, 1), bool)], axis=-1)
    kinds = ("frame", "take") if cls is JointGaussianFiller else ("frame",)
    for kind in kinds:
        filled, prec = with_c.fill_as(clips, mask, kind)
        ref, ref_prec = wide.fill_as(widened(clips, scale), wide_mask, kind)
        assert np.allclose(filled[..., : 3 * M], ref[..., : 3 * M], atol=1e-9)
        assert np.array_equal(filled[..., 3 * M :], clips[..., 3 * M :])  # controls untouched
        assert np.array_equal(filled[~np.repeat(mask, 3, -1).any(-1)], clips[~np.repeat(mask, 3, -1).any(-1)])
        if kind == "take":
            for a, b in zip(prec.matrices, ref_prec.matrices):
                assert np.allclose(a.toarray(), b.toarray())
        else:  # each frame's block over the pose coordinates alone
            for i, t in zip(*np.nonzero(mask.any(-1))):
                a, b = prec.blocks[prec.group[i, t]], ref_prec.blocks[ref_prec.group[i, t]]
                assert a.shape == (3 * M, 3 * M)
                assert np.allclose(a, b[: 3 * M, : 3 * M])
    back = baseline_from_arrays(cls.name, with_c.to_arrays())
    assert back.controls and np.array_equal(back.control_scale, scale)
    assert np.array_equal(back.fill(clips, mask), with_c.fill(clips, mask))
    if cls is JointGaussianFiller:
        with pytest.raises(GraphMoGlowError, match="pose coordinates only"):
            with_c.dense_field(16)
        assert np.array_equal(with_c.fill_dense(clips, mask), with_c.fill(clips, mask))
    with pytest.raises(GraphMoGlowError, match="fitted on 3 joints, clips have 2"):
        with_c.fill(clips[..., 3:], mask[..., 1:])


def test_controls_help_where_they_tell_the_hidden_joint(rng):
    train = driven_clips(rng, 10, 60)
    truth = np.stack(driven_clips(rng, 6, 30))
    mask = np.zeros((6, 30, M), bool)
    mask[:, 8:22, 1] = True
    err = lambda f: np.linalg.norm((f - truth)[..., 3:6], axis=-1)[mask[..., 1]].mean()
    plain = JointGaussianFiller(3, 1e-3, controls=False).fit(train)
    with_c = JointGaussianFiller(3, 1e-3, controls=True).fit(train)
    assert err(with_c.fill(truth, mask)) < 0.5 * err(plain.fill(truth, mask))


def test_the_mixture_with_controls_scores_the_pose_alone(rng):
    train = driven_clips(rng, 6, 50)
    names = [f"d_walk_{s}_{i:03d}" for s in ("a", "b") for i in range(3)]
    kw = dict(half_width=2, ridge_cm2=1e-3, margin=0.0, floor=-np.inf, base_half_width=3)
    plain = StyleGaussianFiller(controls=False, **kw).fit(train, names=names)
    with_c = StyleGaussianFiller(controls=True, **kw).fit(train, names=names)
    assert all(c.controls for c in with_c.components)
    clips = np.stack(driven_clips(rng, 3, 14))
    mask = rng.random((3, 14, M)) < 0.3
    # the pose's marginal of the widened window Gaussian (S + rI) is the pose-only one: the same scores
    for a, b in zip(plain.log_likelihoods(clips, mask), with_c.log_likelihoods(clips, mask)):
        assert np.allclose(a, b, rtol=0, atol=1e-6)
    back = baseline_from_arrays("style_gaussian", with_c.to_arrays())
    assert back.controls and np.array_equal(back.fill(clips, mask), with_c.fill(clips, mask))
    mixed = {**with_c.to_arrays(), **{f"c1.{k}": v for k, v in plain.components[1].to_arrays().items()}}
    mixed.pop("c1.control_scale", None)
    with pytest.raises(GraphMoGlowError, match="differ in whether"):
        baseline_from_arrays("style_gaussian", mixed)
