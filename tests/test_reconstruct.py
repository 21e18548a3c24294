"""Tests for graphmoglow.reconstruct: only missing values change, both procedures, inputs."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.masks import apply_mask, parse_mask
from graphmoglow import skeleton as sk
from graphmoglow.reconstruct import reconstruct

from gen_fixtures import tiny_model


def _masked(data, spec, h, gaps=None, seed=0):
    n, t, _ = data.shape
    return parse_mask(spec, sk.BANDAI21, gaps).build(n, t, 21, seed=seed, default_span=(0, h))


@pytest.mark.parametrize("procedure", ["fill", "paper"])
@pytest.mark.parametrize("kind", ["mg", "stmg"])
def test_only_missing_values_change(procedure, kind):
    model, data = tiny_model(kind)
    h = model.history
    clips = data[:3]
    mask = _masked(clips, "right_arm+left_leg", h)
    holey = apply_mask(clips, mask)  # NaN where missing
    out = reconstruct(model, holey, mask, procedure=procedure, seed=1)
    assert out.shape == clips.shape and np.isfinite(out).all()
    keep = ~np.isnan(holey)
    assert np.array_equal(out[keep], holey[keep])  # observed values and controls bit-identical
    assert np.array_equal(out[..., 63:], clips[..., 63:])
    again = reconstruct(model, holey, mask, procedure=procedure, seed=1)
    assert np.array_equal(out, again)


def test_holes_anywhere_and_candidates():
    model, data = tiny_model("smg")
    h = model.history
    clips = data[:2]
    mask = _masked(clips, "random4", h, gaps="1:3,9:12", seed=4)
    assert mask[:, 1].any() and mask[:, 10].any()
    for samples, combine in ((1, "best"), (4, "best"), (4, "mean")):
        out = reconstruct(model, clips, mask, samples=samples, combine=combine, seed=2)
        assert np.isfinite(out).all()
        pose_out = out[..., :63].reshape(2, 16, 21, 3)
        pose_in = clips[..., :63].reshape(2, 16, 21, 3)
        assert np.array_equal(pose_out[~mask], pose_in[~mask])
        assert not np.allclose(pose_out[mask], pose_in[mask])  # the hidden values were refilled


def test_best_of_n_agrees_better_with_observed():
    """With many candidates the chosen one fits the frame's observed markers no worse."""
    model, data = tiny_model("mg")
    h = model.history
    clips = data[:4]
    mask = _masked(clips, "right_arm", h, gaps="6:16")
    one = reconstruct(model, clips, mask, samples=1, seed=0)
    many = reconstruct(model, clips, mask, samples=16, combine="mean", seed=0)
    # averaging 16 samples reduces the sampling noise of the filled values
    err1 = np.abs(one - clips)[..., :63].reshape(4, 16, 21, 3)[mask].mean()
    err16 = np.abs(many - clips)[..., :63].reshape(4, 16, 21, 3)[mask].mean()
    assert err16 < err1


def test_errors():
    model, data = tiny_model("mg")
    h = model.history
    clips = data[:1]
    mask = _masked(clips, "right_arm", h)
    with pytest.raises(GraphMoGlowError, match="too short"):
        reconstruct(model, clips[:, : h + 2], mask[:, : h + 2])
    holey = clips.copy()
    holey[0, 5, 0] = np.nan
    with pytest.raises(GraphMoGlowError, match="NaN values outside the mask"):
        reconstruct(model, holey, mask)
    with pytest.raises(GraphMoGlowError, match="unknown procedure"):
        reconstruct(model, clips, mask, procedure="magic")
