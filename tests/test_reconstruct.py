"""Tests for graphmoglow.reconstruct: only missing values change, both procedures, inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from graphmoglow import skeleton as sk
from graphmoglow.errors import GraphMoGlowError
from graphmoglow.masks import apply_mask, parse_mask
from graphmoglow.reconstruction import reconstruct

from conftest import CMU, needs_shared
from gen_fixtures import TensorSpy, tiny_model


def _masked(data, spec, h, gaps=None, seed=0):
    n, t, _ = data.shape
    return parse_mask(spec, sk.BANDAI21, gaps).build(n, t, 21, seed=seed, default_span=(0, h))


@pytest.mark.parametrize("procedure", ["fill", "paper", "map"])
@pytest.mark.parametrize("kind", ["mg", "stmg"])
def test_only_missing_values_change(procedure, kind):
    model, data = tiny_model(kind)
    h = model.history
    clips = data[:3]
    mask = _masked(clips, "right_arm+left_leg", h)
    holey = apply_mask(clips, mask)  # NaN where missing
    kw = {}
    if procedure == "map":  # MG's chosen setting anchors to a joint_gaussian start's own density
        from graphmoglow.reconstruction.baselines import make_filler

        if kind == "mg":
            with pytest.raises(GraphMoGlowError, match="needs a Gaussian start.*fill_with_joint_precision"):
                reconstruct(model, holey, mask, procedure="map")
        filler = make_filler("joint_gaussian", half_width=1, ridge_cm2=1e-3).fit(data)
        start, precision = filler.fill_with_joint_precision(np.nan_to_num(holey), mask)
        kw = {"start": start, "start_precision": precision}
    out = reconstruct(model, holey, mask, procedure=procedure, seed=1, **kw)
    assert out.shape == clips.shape and np.isfinite(out).all()
    keep = ~np.isnan(holey)
    assert np.array_equal(out[keep], holey[keep])  # observed values and controls bit-identical
    assert np.array_equal(out[..., 63:], clips[..., 63:])
    again = reconstruct(model, holey, mask, procedure=procedure, seed=1, **kw)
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


def test_mean_of_n_reduces_the_error_of_one_sample():
    """Averaging 16 candidates reduces the sampling noise of the filled values."""
    model, data = tiny_model("mg")
    h = model.history
    clips = data[:4]
    mask = _masked(clips, "right_arm", h, gaps="6:16")
    one = reconstruct(model, clips, mask, samples=1, seed=0)
    many = reconstruct(model, clips, mask, samples=16, combine="mean", seed=0)
    err1 = np.abs(one - clips)[..., :63].reshape(4, 16, 21, 3)[mask].mean()
    err16 = np.abs(many - clips)[..., :63].reshape(4, 16, 21, 3)[mask].mean()
    assert err16 < err1


def test_best_of_n_keeps_the_candidate_closest_to_the_observed_markers():
    """combine="best": at every frame, the filled markers are those of the candidate whose
    *observed* markers are nearest (squared cm) to the observation of that frame."""
    model, data = tiny_model("mg")
    h, n, b = model.history, 6, 4
    clips = data[:b]
    hidden = _masked(clips, "right_arm", h, gaps="6:16")  # frames 6..15 only: one forward pass
    spy = TensorSpy(model)
    out = reconstruct(spy, clips, hidden, samples=n, combine="best", seed=3)
    assert len(spy.sampled) == 10  # one batch of n candidates per frame with holes
    obs = clips[..., :63].reshape(b, 16, 21, 3)
    filled = out[..., :63].reshape(b, 16, 21, 3)
    picks = []
    for t, cand in zip(range(6, 16), spy.sampled):
        cand = cand.numpy().reshape(n, b, 21, 3)
        err = (((cand - obs[None, :, t]) ** 2).sum(-1) * ~hidden[None, :, t]).sum(-1)  # (n, b)
        best = err.argmin(0)
        picks.extend(best.tolist())
        chosen = cand[best, np.arange(b)]
        assert np.array_equal(filled[:, t][hidden[:, t]], chosen[hidden[:, t]])
        assert not np.allclose(filled[:, t][hidden[:, t]], cand.mean(0)[hidden[:, t]])
    assert len(set(picks)) > 2  # the choice really varies: not always the first candidate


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
    from graphmoglow.io.sequence import load_sequence, save_sequence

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
    assert seq.hidden[:, : model.history, 2:5].all() and seq.hidden.sum() == 3 * model.history * 3
    changed = np.abs(seq.clips - clips).reshape(-1, 66)[:, :63].reshape(3, 16, 21, 3).sum(-1) > 0
    assert not (changed & ~seq.hidden).any()  # only the masked joints changed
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
    assert np.isfinite(seq.clips).all() and seq.hidden.sum() == 3 and seq.ground_truth is None
    # BVH input (written by export)
    bvh = tmp_path / "in.bvh"
    assert main(["export", str(src), "--bvh", str(bvh)]) == 0
    assert main(["reconstruct", "--checkpoint", str(ckpt), "--input", str(bvh), "--mask", "Head",
                 "--procedure", "paper", "--out", str(out)]) == 0
    seq = load_sequence(out)
    assert seq.clips.shape[0] == 1 and seq.clips.shape[1] >= 14 and np.isfinite(seq.clips).all()


@pytest.mark.parametrize("procedure, samples, combine", [("fill", 3, "best"), ("fill", 3, "mean"), ("paper", 2, "best")])
def test_float64_model_stays_float64(procedure, samples, combine):
    """A float64 model reconstructs in float64 on its device: every tensor the passes build is
    float64, observed float64 values come back bit-identical, and best-of-N fills are float64
    candidates exactly (a float32 buffer anywhere would round them)."""
    model, data = tiny_model("smg")
    model = model.double()
    h = model.history
    clips = data[:2].astype(np.float64) + 1e-9  # not representable in float32
    hidden = _masked(clips, "right_arm", h, gaps="1:3,9:12")
    spy = TensorSpy(model)
    out = reconstruct(spy, clips, hidden, procedure, samples, combine, seed=1)
    assert out.dtype == np.float64
    assert spy.float_dtypes() == {torch.float64} and spy.devices() == {model.mean.device}
    pose_out, pose_in = out[..., :63].reshape(2, 16, 21, 3), clips[..., :63].reshape(2, 16, 21, 3)
    assert np.array_equal(pose_out[~hidden], pose_in[~hidden]) and np.array_equal(out[..., 63:], clips[..., 63:])
    if combine == "best" and procedure == "fill":
        cands = np.concatenate([c.numpy().reshape(-1, 21, 3) for c in spy.sampled])
        for i, t in zip(*np.nonzero(hidden.any(-1))):
            j = hidden[i, t]
            assert any(np.array_equal(pose_out[i, t][j], c[j]) for c in cands)


def test_reconstruct_job_defaults_and_python_call(tmp_path):
    """reconstruct(), ReconstructConfig and the CLI share their defaults (8 candidates,
    averaged), and reconstruct_file writes what the command writes."""
    import argparse

    from graphmoglow.cli import config_from_args
    import inspect

    from gen_fixtures import write_checkpoint

    from graphmoglow.cli import main
    from graphmoglow.io.sequence import load_sequence, save_sequence
    from graphmoglow.reconstruction.job import ReconstructConfig, add_reconstruct_arguments, reconstruct_file

    parser = argparse.ArgumentParser()
    add_reconstruct_arguments(parser)
    args = parser.parse_args(["--checkpoint", "c.pt", "--input", "i.npz", "--out", "o.npz"])
    cfg = config_from_args(ReconstructConfig, args)
    assert cfg == ReconstructConfig(checkpoint="c.pt", input="i.npz", out="o.npz")
    sig = inspect.signature(reconstruct).parameters
    assert (sig["samples"].default, sig["combine"].default) == (cfg.samples, cfg.combine) == (None, "mean")
    # the job's "auto" is map where the checkpoint carries its start, else the engine's default
    assert cfg.procedure == "auto" and sig["procedure"].default == "fill"
    model, data = tiny_model("mg")
    ckpt = tmp_path / "m.pt"
    write_checkpoint(ckpt, model)
    src = tmp_path / "in.npz"
    save_sequence(src, data[:2], np.zeros((2, 16, 21), bool), np.zeros((2, 16), bool), np.arange(2),
                  {"skeleton": sk.BANDAI21.to_dict(), "fps": 20.0})
    path = reconstruct_file(ReconstructConfig(checkpoint=str(ckpt), input=str(src), out=str(tmp_path / "py.npz"),
                                              mask="right_arm", seed=5))
    assert main(["reconstruct", "--checkpoint", str(ckpt), "--input", str(src), "--mask", "right_arm", "--seed", "5",
                 "--out", str(tmp_path / "cli.npz")]) == 0
    py, cli = load_sequence(path), load_sequence(tmp_path / "cli.npz")
    for name in ("clips", "hidden", "generated", "seed_index", "origin", "ground_truth"):
        assert np.array_equal(getattr(py, name), getattr(cli, name)), name
    assert py.header["samples_run"] == 8 and py.header["hidden_marker_error_cm"] > 0


def test_reconstruct_command_map_from_a_baseline_with_foot_lock_and_bvh(tmp_path, capsys):
    # Files in, files out: --procedure map started from the spatio-temporal Gaussian fitted on a
    # prepared folder's training split, the feet locked afterwards, the filled take also as BVH.
    from gen_fixtures import write_checkpoint, write_prepared

    from graphmoglow.cli import main
    from graphmoglow.io.bvh import read_bvh
    from graphmoglow.io.sequence import load_sequence, save_sequence

    model, data = tiny_model("mg")
    ckpt = tmp_path / "m.pt"
    write_checkpoint(ckpt, model)
    flat = data.reshape(-1, data.shape[-1])
    write_prepared(tmp_path / "prep", {"train": list(data), "test": list(data[:2])}, flat.mean(0), flat.std(0) + 1e-3)
    src = tmp_path / "take.npz"
    save_sequence(src, data[:2], np.zeros(data[:2].shape[:2] + (21,), bool), np.zeros(data[:2].shape[:2], bool),
                  np.arange(2), {"skeleton": sk.BANDAI21.to_dict(), "fps": 20.0})
    out, bvh = tmp_path / "filled.npz", tmp_path / "filled.bvh"
    args = ["reconstruct", "--checkpoint", str(ckpt), "--input", str(src), "--mask", "right_arm",
            "--procedure", "map", "--map-start", "st_gaussian:half_width=1,ridge_cm2=1e-3", "--map-set", "steps=3"]
    assert main(args + ["--out", str(out)]) == 2  # a baseline start needs --data
    assert "--data" in capsys.readouterr().err
    assert main(args[:-4] + args[-2:] + ["--out", str(out)]) == 2  # so does the default start
    assert "style_gaussian is fitted on training data" in capsys.readouterr().err
    assert not out.exists()
    gauss = ["--map-set", "anchor=1", "--map-set", "anchor_metric=gaussian"]
    assert main(args[:-4] + ["--map-start", "fill"] + args[-2:] + gauss + ["--out", str(out)]) == 2
    assert "needs a Gaussian --map-start" in capsys.readouterr().err  # the gaussian anchor's precision
    assert main(args[:-4] + ["--map-start", "linear"] + args[-2:] + gauss + ["--data", str(tmp_path / "prep"),
                                                                              "--out", str(out)]) == 2
    assert "no precision" in capsys.readouterr().err and not out.exists()
    assert main(args + gauss + ["--data", str(tmp_path / "prep"), "--out", str(out)]) == 0
    assert load_sequence(out).header["settings"]["map_set"][-1] == "anchor_metric=gaussian"
    assert load_sequence(out).header["map"]["anchor_metric"] == "gaussian"
    assert main(args + ["--data", str(tmp_path / "prep"), "--out", str(out)]) == 2  # MG's chosen metric: joint
    assert "no joint precision" in capsys.readouterr().err
    joint = [a.replace("st_gaussian", "joint_gaussian") for a in args]
    assert main(joint + ["--data", str(tmp_path / "prep"), "--foot-lock", "--bvh", str(bvh), "--bf16",
                         "--out", str(out)]) == 0
    assert load_sequence(out).header["map"]["anchor_metric"] == "joint"
    assert load_sequence(out).header["map"]["tol"] == 0.0  # MG's chosen setting runs every step
    seq = load_sequence(out)
    assert seq.header["settings"]["procedure"] == "map" and "foot_lock" in seq.header
    assert np.isfinite(seq.clips).all() and np.array_equal(seq.clips[..., 63:], data[:2, :, 63:])
    assert read_bvh(bvh).n_frames == data.shape[1]
    assert main(joint + ["--data", str(tmp_path / "prep"), "--map-set", "tol=1e-3", "--map-set", "min_steps=2",
                         "--map-set", "workers=2", "--out", str(out)]) == 0
    assert ({k: load_sequence(out).header["map"][k] for k in ("tol", "min_steps", "workers")}
            == {"tol": 1e-3, "min_steps": 2, "workers": 2})


def test_map_set_names_map_config_fields_and_help_states_defaults(capsys):
    import argparse

    from graphmoglow.errors import GraphMoGlowError
    from graphmoglow.reconstruction.job import add_reconstruct_arguments, parse_map_sets

    assert parse_map_sets(["steps=50", "lr=0.05", "interior_objective=joint", "workers=2"]) == {
        "steps": 50, "lr": 0.05, "interior_objective": "joint", "workers": 2}
    for bad in (["stepz=3"], ["steps"], ["bf16=true"]):
        with pytest.raises(GraphMoGlowError, match="--map-set expects key=value"):
            parse_map_sets(bad)
    p = argparse.ArgumentParser()
    add_reconstruct_arguments(p)
    text = p.format_help()
    flags = {a for action in p._actions for a in action.option_strings if a.startswith("--")} - {"--help"}
    assert len(flags) <= 18 and "--map-set" in flags and not any(f.startswith("--map-") and f not in (
        "--map-set", "--map-start") for f in flags)
    assert "test set" not in text and "RESULTS" not in text and "steps=250" not in text  # defaults, not results


def _shipped_like(tmp_path, with_start: bool):
    """A tiny MG exported as a shipped model, carrying a fitted joint Gaussian start or not."""
    from gen_fixtures import write_checkpoint

    from graphmoglow.checkpoint import export_weights
    from graphmoglow.io.sequence import save_sequence
    from graphmoglow.reconstruction.starts import fit_baseline

    model, data = tiny_model("mg")
    raw = tmp_path / "raw.pt"
    write_checkpoint(raw, model)
    start = None
    if with_start:
        filler = fit_baseline("joint_gaussian", data, {"half_width": 2, "ridge_cm2": 1e-2})
        start = {"name": "joint_gaussian", "arrays": filler.to_arrays(compact=True)}
    ship = tmp_path / "ship.pt"
    export_weights(raw, ship, map_start=start)
    src = tmp_path / "in.npz"
    save_sequence(src, data[:2], np.zeros((2, 16, 21), bool), np.zeros((2, 16), bool), np.arange(2),
                  {"skeleton": sk.BANDAI21.to_dict(), "fps": 20.0})
    return ship, src, data


def test_default_reconstruct_runs_map_from_the_start_the_checkpoint_carries(tmp_path, capsys):
    from graphmoglow.cli import main
    from graphmoglow.io.sequence import load_sequence

    ship, src, data = _shipped_like(tmp_path, with_start=True)
    out = tmp_path / "out.npz"
    assert main(["reconstruct", "--checkpoint", str(ship), "--input", str(src), "--mask", "right_arm",
                 "--map-set", "steps=3", "--precision", "fp32", "--out", str(out)]) == 0  # no --data
    seq = load_sequence(out)
    assert seq.header["procedure_run"] == "map" and seq.header["map_start_from"] == "checkpoint"
    printed = capsys.readouterr().out
    assert "(map)" in printed and "per joint (cm): UpperArm_R" in printed
    with np.load(out) as z:
        filled = z["filled"]
    assert filled.sum() == 2 * 4 * 3 and np.array_equal(filled, seq.hidden)  # the right arm, the first H = 4 frames
    assert np.array_equal(seq.clips[..., 63:], data[:2, :, 63:])  # controls, bit for bit
    pose_obs = ~np.repeat(filled, 3, axis=-1)
    assert np.array_equal(seq.clips[..., :63][pose_obs], data[:2, :, :63][pose_obs])  # observed, bit for bit
    assert set(seq.header["per_joint_error_cm"]) == {sk.BANDAI21.names[j] for j in np.flatnonzero(filled.any((0, 1)))}
    assert np.isfinite(seq.clips).all()


def test_default_reconstruct_without_a_carried_start_says_it_runs_fill(tmp_path, capsys):
    from graphmoglow.cli import main
    from graphmoglow.io.sequence import load_sequence

    ship, src, _ = _shipped_like(tmp_path, with_start=False)
    out = tmp_path / "out.npz"
    assert main(["reconstruct", "--checkpoint", str(ship), "--input", str(src), "--mask", "right_arm",
                 "--samples", "1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "procedure fill" in err and "--data" in err and len(err.strip().splitlines()) == 1
    assert load_sequence(out).header["procedure_run"] == "fill"


def test_gaps_outside_the_take_name_its_length(tmp_path, capsys):
    from graphmoglow.cli import main

    ship, src, _ = _shipped_like(tmp_path, with_start=False)
    out = tmp_path / "out.npz"
    assert main(["reconstruct", "--checkpoint", str(ship), "--input", str(src), "--mask", "right_arm",
                 "--gaps", "40:60", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "16 frames" in err and "0-15" in err and not out.exists()


@needs_shared(CMU)
@pytest.mark.skipif(not (Path(__file__).resolve().parents[1] / "models" / "mg-bandai2.pt").is_file(),
                    reason="needs the shipped mg-bandai2")
@pytest.mark.parametrize("take", ["cgspeed_3dsmax_131/131_02.bvh", "iclone_cc_60fps/007_05.bvh"])
def test_a_take_of_another_skeleton_is_retargeted_filled_and_brought_back(tmp_path, capsys, take):
    # A CMU / iClone take read by role in the shipped Bandai model's skeleton: retargeted per bone,
    # filled, brought back; observed values and controls bit-identical to the take as read.
    from graphmoglow.cli import main
    from graphmoglow.io.sequence import load_sequence
    from graphmoglow.reconstruction.job import read_input

    out = tmp_path / "out.npz"
    assert main(["reconstruct", "--checkpoint", "mg-bandai2", "--input", str(CMU / take), "--mask", "right_arm",
                 "--gaps", "20:30", "--map-set", "steps=5", "--out", str(out), "--bvh", str(tmp_path / "o.bvh")]) == 0
    assert "retargeted: every bone at the model's length" in capsys.readouterr().out
    seq = load_sequence(out)
    clips, *_ = read_input(CMU / take, sk.BANDAI21, 20.0)
    assert seq.header["retarget"]["kind"] == "per-bone" and np.isfinite(seq.clips).all()
    obs = ~np.repeat(seq.hidden, 3, axis=-1)
    assert np.array_equal(seq.clips[..., :63][obs], clips[..., :63][obs])
    assert np.array_equal(seq.clips[..., 63:], clips[..., 63:])
    # the fill keeps the take's own bone lengths (median over the observed frames)
    pose = seq.clips[0, 20:30, :63].reshape(10, 21, 3)
    truth = clips[0, :, :63].reshape(-1, 21, 3)
    for p, c in ((18, 19), (19, 20)):
        want = np.median(np.linalg.norm(truth[:, c] - truth[:, p], axis=-1))
        np.testing.assert_allclose(np.linalg.norm(pose[:, c] - pose[:, p], axis=-1), want, rtol=1e-3)
    assert seq.header["hidden_marker_error_cm"] < 15.0


def test_map_set_expert_and_reverse_model_join_the_density(tmp_path, capsys):
    # --map-set expert=CKPT / reverse_model=CKPT: map ascends a product of the flows
    # (density.MapDensity); a flow of another history is refused in one line, exit 2.
    from graphmoglow.cli import main
    from graphmoglow.io.sequence import load_sequence

    from gen_fixtures import write_checkpoint

    ship, src, data = _shipped_like(tmp_path, with_start=True)
    other, _ = tiny_model("mg", seed=1)
    write_checkpoint(tmp_path / "other.pt", other)
    far, _ = tiny_model("mg", history=3)
    write_checkpoint(tmp_path / "far.pt", far)
    base = ["reconstruct", "--checkpoint", str(ship), "--input", str(src), "--mask", "right_arm",
            "--map-set", "steps=3", "--precision", "fp32"]
    outs = {}
    for name, extra in (("plain", []), ("expert", ["--map-set", f"expert={tmp_path / 'other.pt'}",
                                                   "--map-set", "expert_weight=0.3"]),
                        ("reverse", ["--map-set", f"reverse_model={tmp_path / 'other.pt'}"])):
        assert main(base + extra + ["--out", str(tmp_path / f"{name}.npz")]) == 0
        outs[name] = load_sequence(tmp_path / f"{name}.npz")
    assert outs["expert"].header["map"]["expert_weight"] == 0.3
    for name in ("expert", "reverse"):
        assert not np.array_equal(outs[name].clips, outs["plain"].clips)
        obs = ~np.repeat(outs[name].hidden, 3, axis=-1)
        assert np.array_equal(outs[name].clips[..., :63][obs], data[:2, :, :63][obs])
    capsys.readouterr()
    assert main(base + ["--map-set", f"expert={tmp_path / 'far.pt'}", "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert "far.pt" in err and "share skeleton, history" in err and len(err.splitlines()) == 1
