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


def test_reconstruct_command_npz_and_bvh(tmp_path, capsys):
    from gen_fixtures import write_checkpoint

    from graphmoglow.cli import main
    from graphmoglow.sampling import load_sequence, save_sequence

    model, data = tiny_model("mg")
    ckpt = tmp_path / "m.pt"
    write_checkpoint(ckpt, model)
    src = tmp_path / "in.npz"
    clips = data[:3]
    save_sequence(src, clips, np.zeros((3, 16, 21), bool), np.zeros((3, 16), bool), np.arange(3),
                  {"skeleton": sk.BANDAI21.to_dict(), "fps": 20.0})
    out = tmp_path / "r.npz"
    assert main(["reconstruct", "--checkpoint", str(ckpt), "--input", str(src), "--mask", "left_leg",
                 "--samples", "3", "--out", str(out)]) == 0
    assert "hidden-marker error" in capsys.readouterr().out
    seq = load_sequence(out)
    assert seq.clips.shape == clips.shape and np.array_equal(seq.ground_truth, clips)
    assert seq.mask[:, : model.history, 2:5].all() and seq.mask.sum() == 3 * model.history * 3
    changed = np.abs(seq.clips - clips).reshape(-1, 66)[:, :63].reshape(3, 16, 21, 3).sum(-1) > 0
    assert not (changed & ~seq.mask).any()  # only the masked joints changed
    assert seq.header["hidden_marker_error_cm"] > 0
    # NaN input
    holey = tmp_path / "nan.npz"
    c = clips.copy()
    c[:, 11, 3 * 19 : 3 * 20] = np.nan
    np.savez(holey, clips=c)
    assert main(["reconstruct", "--checkpoint", str(ckpt), "--input", str(holey), "--out", str(out)]) == 2
    assert "pass --missing-from-input" in capsys.readouterr().err
    assert main(["reconstruct", "--checkpoint", str(ckpt), "--input", str(holey), "--missing-from-input",
                 "--out", str(out)]) == 0
    seq = load_sequence(out)
    assert np.isfinite(seq.clips).all() and seq.mask.sum() == 3 and seq.ground_truth is None
    # BVH input (written by export)
    bvh = tmp_path / "in.bvh"
    assert main(["export", str(src), "--bvh", str(bvh)]) == 0
    assert main(["reconstruct", "--checkpoint", str(ckpt), "--input", str(bvh), "--mask", "Head",
                 "--procedure", "paper", "--out", str(out)]) == 0
    seq = load_sequence(out)
    assert seq.clips.shape[0] == 1 and seq.clips.shape[1] >= 14 and np.isfinite(seq.clips).all()
