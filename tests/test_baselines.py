"""Gap-filling baselines: exact on motions they can represent, observed values untouched."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.baselines import BASELINES, PCAFiller, make_filler
from graphmoglow.errors import GraphMoGlowError

M = 6  # small skeletons keep these fast
D = 3 * M + 3


def low_rank_frames(rng: np.random.Generator, n: int, rank: int = 3, noise: float = 0.0) -> np.ndarray:
    """(n, D) frames whose poses lie on a `rank`-dimensional affine subspace (plus noise)."""
    basis = rng.normal(size=(rank, 3 * M)) * 10
    pose = 20 + rng.normal(size=(n, rank)) @ basis + noise * rng.normal(size=(n, 3 * M))
    return np.concatenate([pose, rng.normal(size=(n, 3))], axis=1)


def hidden_error(filled: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    d = np.linalg.norm((filled - truth)[..., : 3 * M].reshape(*mask.shape, 3), axis=-1)
    return float(d[mask].mean())


@pytest.mark.parametrize("name", BASELINES)
def test_observed_values_bit_identical(rng, name):
    train = low_rank_frames(rng, 200)
    clips = low_rank_frames(rng, 2 * 12).reshape(2, 12, D).astype(np.float32)
    mask = rng.random((2, 12, M)) < 0.3
    mask[:, 0] = mask[:, -1] = False  # interpolation needs observations somewhere
    holey = clips.copy()
    holey[..., : 3 * M][np.repeat(mask, 3, axis=-1)] = np.nan  # hidden values must never be read
    filler = make_filler(name).fit(train)
    out = filler.fill(holey, mask)
    assert out.dtype == np.float32 and out.shape == clips.shape
    observed = np.concatenate([np.repeat(~mask, 3, axis=-1), np.ones((2, 12, 3), bool)], axis=-1)
    assert np.array_equal(out[observed].view(np.uint32), clips[observed].view(np.uint32))
    assert np.isfinite(out).all()
    assert not np.shares_memory(out, holey)


def test_linear_interpolation_exact_and_ends_held():
    t = np.arange(10.0)
    clips = np.zeros((1, 10, D))
    clips[0, :, 3:6] = np.stack([2 * t, -t + 1, 0.5 * t], axis=1)  # joint 1 moves linearly
    mask = np.zeros((1, 10, M), bool)
    mask[0, 3:7, 1] = True  # interior gap
    mask[0, 8:, 1] = True  # gap at the end: hold frame 7
    out = make_filler("linear").fill(clips, mask)
    np.testing.assert_allclose(out[0, 3:7, 3:6], clips[0, 3:7, 3:6])
    np.testing.assert_allclose(out[0, 8:, 3:6], np.broadcast_to(clips[0, 7, 3:6], (2, 3)))


def test_cubic_spline_exact_on_cubic_motion():
    t = np.arange(20.0)
    clips = np.zeros((1, 20, D))
    clips[0, :, 6] = 0.01 * t**3 - 0.2 * t**2 + t
    mask = np.zeros((1, 20, M), bool)
    mask[0, 5:12, 2] = True
    mask[0, :2, 2] = True  # start gap: hold frame 2
    out = make_filler("cubic").fill(clips, mask)
    np.testing.assert_allclose(out[0, 5:12, 6], clips[0, 5:12, 6], atol=1e-9)
    np.testing.assert_allclose(out[0, :2, 6], clips[0, 2, 6])
    lin = make_filler("linear").fill(clips, mask)
    interior = mask.copy()
    interior[0, :2] = False  # the held start is equally wrong for both
    assert hidden_error(lin, clips, interior) > 0.1  # a cubic is not linear: the test can tell


def test_interpolation_all_hidden_joint(rng):
    clips = low_rank_frames(rng, 8).reshape(1, 8, D)
    mask = np.zeros((1, 8, M), bool)
    mask[0, :, 4] = True
    with pytest.raises(GraphMoGlowError, match="hidden in every frame"):
        make_filler("linear").fill(clips, mask)
    train = low_rank_frames(rng, 50)
    out = make_filler("cubic").fit(train).fill(clips, mask)
    np.testing.assert_allclose(out[0, :, 12:15], np.broadcast_to(train[:, 12:15].mean(0), (8, 3)))


@pytest.mark.parametrize("name", ["gaussian", "pca"])
def test_per_frame_fillers_exact_on_low_rank_poses(rng, name):
    frames = low_rank_frames(rng, 340, rank=3)  # one draw: train and test share the subspace
    train, test = frames[:300], frames[300:].reshape(4, 10, D)
    mask = np.zeros((4, 10, M), bool)
    mask[:, :, [1, 4]] = True  # 2 of 6 joints hidden: 12 observed coordinates, rank 3
    mask[0, :5, 0] = True  # a second pattern
    filler = make_filler(name, **({"k": 3} if name == "pca" else {})).fit(train)
    out = filler.fill(test, mask)
    assert hidden_error(out, test, mask) < 1e-4
    mean = make_filler("mean").fit(train).fill(test, mask)
    assert hidden_error(mean, test, mask) > 1.0


def test_pca_k_chosen_on_validation(rng):
    frames = low_rank_frames(rng, 700, rank=3, noise=0.3)
    train, val = frames[:500], frames[500:].reshape(10, 20, D)
    mask = np.zeros((10, 20, M), bool)
    mask[:, :, 2] = True
    pca = PCAFiller().fit(train, val, mask)
    assert 3 <= pca.k <= 6
    assert pca.validation[pca.k] == min(pca.validation.values())
    assert pca.validation[1] > 3 * pca.validation[pca.k]
    with pytest.raises(GraphMoGlowError, match="validation mask"):
        PCAFiller().fit(train, val)


def test_bad_input(rng):
    clips = low_rank_frames(rng, 10).reshape(1, 10, D)
    mask = np.zeros((1, 10, M), bool)
    with pytest.raises(GraphMoGlowError, match="mask has shape"):
        make_filler("linear").fill(clips, mask[..., :3])
    with pytest.raises(GraphMoGlowError, match="boolean"):
        make_filler("linear").fill(clips, mask.astype(int))
    bad = clips.copy()
    bad[0, 2, 0] = np.nan  # observed NaN
    with pytest.raises(GraphMoGlowError, match="NaN"):
        make_filler("linear").fill(bad, mask)
    mask[0, 1, 1] = True
    with pytest.raises(GraphMoGlowError, match="fitted"):
        make_filler("gaussian").fill(clips, mask)
    with pytest.raises(GraphMoGlowError, match="unknown baseline"):
        make_filler("magic")


# --- sanity figures on the prepared Bandai set (REFERENCE_NOTES: mean pose 9-18 cm; PCA 5.7 /
# 11.2 and conditional Gaussian 3.0 / 6.5 for right arm / left leg).  Reads the prepared folder
# that `graphmoglow prepare` writes (the session fixture `bandai_prepared`).


def test_bandai_gap_filling_sanity_figures(bandai_prepared):
    PREPARED = bandai_prepared
    from graphmoglow.skeleton import BANDAI21

    frames = {s: np.load(PREPARED / f"{s}.npz")["frames"].astype(np.float64) for s in ("train", "val", "test")}
    train, val, test = frames["train"][::2], frames["val"][::5, None], frames["test"][::5, None]
    m = BANDAI21.n_joints

    def hidden(group, n):
        mask = np.zeros((n, 1, m), bool)
        mask[..., list(BANDAI21.groups[group])] = True
        return mask

    def err(filled, truth, mask):
        d = np.linalg.norm((filled - truth)[..., :-3].reshape(*mask.shape, 3), axis=-1)
        return d[mask].mean()

    got = {}
    for group in ("right_arm", "left_leg"):
        mt = hidden(group, len(test))
        for name in ("mean", "gaussian", "pca"):
            f = make_filler(name, **({"ks": [1, 2, 4, 6, 8, 10, 15, 20]} if name == "pca" else {}))
            f.fit(train, val, hidden(group, len(val))) if name == "pca" else f.fit(train)
            got[group, name] = err(f.fill(test, mt), test, mt)
    assert 2.5 < got["right_arm", "gaussian"] < 3.6 and 5.5 < got["left_leg", "gaussian"] < 7.5
    assert 4.8 < got["right_arm", "pca"] < 6.5 and 9.5 < got["left_leg", "pca"] < 12.5
    assert 9 < got["right_arm", "mean"] < 18 and 9 < got["left_leg", "mean"] < 18
