"""`reconstruction.guard`: map's out-of-content guard -- the typicality it judges by, when it
fires, what it sets back, and the job applying it from the reference a checkpoint carries."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.features import split
from graphmoglow.reconstruction.guard import apply_guard, guard_fires, guard_reference, typicality

from gen_fixtures import tiny_model


def test_typicality_is_the_mean_log_likelihood_of_the_frames_its_rule_scores():
    model, data = tiny_model("mg")
    clips = data[:4].astype(np.float32)
    n, t_len, _ = clips.shape
    h = model.history
    hidden = np.zeros((n, t_len, model.n_joints), bool)
    hidden[1, : h + 2, 3] = True      # take 1: frames H+2.. are observed, H+3.. with their history
    hidden[2, :, 0] = True            # take 2: nothing to judge by
    hidden[3, ::4, 5] = True          # take 3: short dropouts; no frame observed with its history
    with torch.no_grad():
        logp = model.log_prob(torch.as_tensor(clips)).double().numpy()  # (N, T - H): frame t at t - H
    tau = typicality(model, clips, hidden)  # the default: frames observed themselves
    assert tau[0] == pytest.approx(logp[0].mean() / model.pose_dim, rel=1e-6)
    assert tau[1] == pytest.approx(logp[1, 2:].mean() / model.pose_dim, rel=1e-6)
    assert np.isnan(tau[2])
    kept = np.arange(h, t_len) % 4 != 0
    assert tau[3] == pytest.approx(logp[3, kept].mean() / model.pose_dim, rel=1e-6)
    old = typicality(model, clips, hidden, scored="history")  # round 10: frames t-H..t all observed
    assert old[0] == pytest.approx(tau[0], rel=1e-9)
    assert old[1] == pytest.approx(logp[1, h + 2 :].mean() / model.pose_dim, rel=1e-6)
    assert np.isnan(old[2]) and np.isnan(old[3])
    with pytest.raises(GraphMoGlowError, match="complete take"):
        typicality(model, np.where(hidden.repeat(3, -1).any(-1, keepdims=True), np.nan, clips), hidden)
    with pytest.raises(GraphMoGlowError, match="unknown typicality rule 'all'"):
        typicality(model, clips, hidden, scored="all")


def test_a_take_is_judged_by_the_rule_its_reference_was_computed_under():
    model, data = tiny_model("mg")
    clips = data[:4].astype(np.float32)
    hidden = np.zeros(clips.shape[:2] + (model.n_joints,), bool)
    hidden[:, ::4, 5] = True  # dropouts: the round-10 rule has nothing to judge by
    new = guard_reference(model, clips, hidden)
    assert new["scored"] == "observed" and np.isfinite(list(new["quantiles"].values())).all()
    with pytest.raises(GraphMoGlowError, match="no validation window"):
        guard_reference(model, clips, hidden, scored="history")
    lowest = {"quantiles": {"0.5": -1e9}}  # a round-10 reference (no rule recorded): fires on NaN only
    _, fired_old, tau_old = apply_guard(model, hidden, clips, clips, lowest, 0.5)
    assert np.isnan(tau_old).all() and fired_old.all()
    _, fired_new, tau_new = apply_guard(model, hidden, clips, clips, {**lowest, "scored": "observed"}, 0.5)
    assert np.isfinite(tau_new).all() and not fired_new.any()


def test_the_guard_fires_below_the_references_quantile_and_sets_back_only_hidden_entries():
    model, data = tiny_model("mg")
    clips = data[:4].astype(np.float32)
    hidden = np.zeros(clips.shape[:2] + (model.n_joints,), bool)
    hidden[:, :4, 18:21] = True
    tau = typicality(model, clips, hidden)
    reference = guard_reference(model, clips, hidden)
    assert set(reference["quantiles"]) >= {"0.05", "0.5"} and reference["n_windows"] == 4
    low = {"quantiles": {"0.5": float(np.median(tau))}, "scored": "observed"}
    fires = guard_fires(tau, low, 0.5)
    assert fires.tolist() == (tau < np.median(tau)).tolist() and 0 < fires.sum() < 4
    assert guard_fires(np.array([np.nan]), low, 0.5).all()  # nothing to judge by: the start stays
    with pytest.raises(GraphMoGlowError, match="no quantile 0.2"):
        guard_fires(tau, low, 0.2)
    filled = clips + 1.0  # stand-ins: map's result everywhere off by 1 cm, the start = the clips
    out, fired, tau2 = apply_guard(model, hidden, filled, clips, low, 0.5)
    assert np.array_equal(fired, fires) and np.allclose(tau2, tau, equal_nan=True)
    pose_out, pose_fill, pose_start = split(out)[0], split(filled)[0], split(clips)[0]
    back = hidden & fires[:, None, None]
    assert np.array_equal(pose_out[back], pose_start[back])                   # fired: the start
    assert np.array_equal(pose_out[hidden & ~back], pose_fill[hidden & ~back])  # the others: map's
    assert np.array_equal(pose_out[~hidden], pose_fill[~hidden]) and np.array_equal(split(out)[1], split(filled)[1])


def test_reconstruct_applies_the_guard_the_checkpoint_carries_and_guard_0_turns_it_off(tmp_path, capsys):
    from test_reconstruct import _shipped_like

    from graphmoglow.checkpoint import export_weights
    from graphmoglow.cli import main
    from graphmoglow.io.sequence import load_sequence

    ship, src, data = _shipped_like(tmp_path, with_start=True)
    from graphmoglow.reconstruction.chosen import GUARD_QUANTILE

    every = {"quantiles": {f"{GUARD_QUANTILE:g}": 1e9}, "n_windows": 1}  # every take "unfamiliar"
    export_weights(ship, ship, ood_guard=every)
    args = ["reconstruct", "--checkpoint", str(ship), "--input", str(src), "--mask", "right_arm", "--map-set",
            "steps=3", "--precision", "fp32"]
    assert main(args + ["--out", str(tmp_path / "guarded.npz")]) == 0
    assert "out-of-content guard: 2 of 2 takes" in capsys.readouterr().out
    guarded = load_sequence(tmp_path / "guarded.npz")
    assert guarded.header["ood_guard"]["fired"] == 2 and guarded.header["ood_guard"]["applied"]
    assert guarded.header["ood_guard"]["scored"] == "history"  # a reference without a rule: round 10's
    assert main(args + ["--map-set", "steps=0", "--out", str(tmp_path / "start.npz")]) == 0  # map's start itself
    assert np.array_equal(guarded.clips, load_sequence(tmp_path / "start.npz").clips)
    assert main(args + ["--map-set", "guard=0", "--out", str(tmp_path / "off.npz")]) == 0
    off = load_sequence(tmp_path / "off.npz")
    assert off.header["ood_guard"] == {"applied": False, "why": "off"}
    assert not np.array_equal(off.clips, guarded.clips)  # map's own fill
    assert main(args + ["--map-set", "guard=1.5", "--out", str(tmp_path / "bad.npz")]) == 2
