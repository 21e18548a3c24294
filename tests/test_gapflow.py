"""GapFlow, the two-sided gap model: invertibility and log-det (float64, autograd Jacobian), the
hidden density's bookkeeping, the fill's guarantees (observed values bit-identical, chunking and
seeds), the training masks, and a training run that resumes to the same weights."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from graphmoglow import skeleton as sk
from graphmoglow.gapflow import GapFlowConfig, build_gapflow
from graphmoglow.masks import training_mask
from graphmoglow.reconstruction.gapfill import gap_fill

from motion_fixtures import walking_clips

TINY = GapFlowConfig(width=8, dilations=(1, 2), steps=2, hidden=16, layers=1, base="none")


def tiny_gapflow(dtype=torch.float64, seed: int = 0):
    data = walking_clips(4, 24, np.random.default_rng(seed))
    flat = data.reshape(-1, data.shape[-1])
    torch.manual_seed(seed)
    model = build_gapflow(TINY, sk.BANDAI21, flat.mean(0), flat.std(0) + 1e-3)
    with torch.no_grad():  # zero-initialised heads make an identity flow; nudge every weight
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model.to(dtype).eval(), data


def _hidden(rng, n, t, m=21):
    return np.stack([training_mask(rng, t, sk.BANDAI21) for _ in range(n)])


def test_flow_round_trip_and_logdet_match_autograd():
    model, data = tiny_gapflow()
    clips = torch.from_numpy(data[:1]).double()
    hidden = torch.zeros(1, 24, 21, dtype=torch.bool)
    hidden[0, 5:9, 18:21] = True
    cond = model.conditioning(clips, hidden)[0, 6]
    v = torch.randn(63, dtype=torch.float64)

    def f(x):
        return model.flow(x[None, None, None, :], cond[None, None])[0][0, 0, 0]

    z, logdet, _ = model.flow(v[None, None, None, :], cond[None, None])
    back, inv_logdet, _ = model.flow.inverse(z, cond[None, None])
    assert torch.allclose(back[0, 0, 0], v, atol=1e-10)
    jac = torch.autograd.functional.jacobian(f, v)
    assert torch.allclose(logdet[0, 0], torch.linalg.slogdet(jac)[1], atol=1e-8)
    assert torch.allclose(inv_logdet, -logdet, atol=1e-10)


def test_hidden_density_is_the_flow_density_less_the_noise():
    """log p(hidden | rest) = log p_flow(v) - log N(noise at the observed coordinates) - log std."""
    model, data = tiny_gapflow()
    clips = torch.from_numpy(data[:2]).double()
    hidden = torch.from_numpy(_hidden(np.random.default_rng(3), 2, 24))
    noise = torch.randn(2, 24, 63, dtype=torch.float64)
    logp, count = model.log_prob_hidden(clips, hidden, noise)
    sel = hidden.any(-1)
    assert logp.shape == (int(sel.sum()),) and torch.equal(count, hidden[sel].sum(-1).double() * 3)
    # the same frames through the flow by hand
    xs = (clips - model.mean) / model.std
    seen3 = (~hidden).repeat_interleave(3, -1)
    cond = model.conditioning(clips, hidden)[sel]
    v = torch.where(seen3[sel], noise[sel], xs[..., :63][sel] - model.head(cond))  # the residual from the mean head
    z, logdet, _ = model.flow(v[None, :, None, :], cond[None])
    flow = (-0.5 * (z[0, :, 0] ** 2 + np.log(2 * np.pi))).sum(-1) + logdet[0]
    gauss = (-0.5 * (noise[sel] ** 2 + np.log(2 * np.pi)) * seen3[sel]).sum(-1)
    log_std = (torch.log(model.std[:63]) * ~seen3[sel]).sum(-1)
    assert torch.allclose(logp, flow - gauss - log_std, atol=1e-9)


def test_fill_keeps_observed_values_and_controls_bit_identical():
    model, data = tiny_gapflow(torch.float32)
    hidden = _hidden(np.random.default_rng(4), 4, 24)
    clips = data.astype(np.float32).copy()
    clips[..., :63][np.repeat(hidden, 3, -1)] = np.nan
    filled, spread = gap_fill(model, clips, hidden, samples=4, seed=1)
    obs = ~np.repeat(hidden, 3, -1)
    assert np.array_equal(filled[..., :63][obs], clips[..., :63][obs])
    assert np.array_equal(filled[..., 63:], clips[..., 63:])
    assert np.isfinite(filled).all()
    assert (spread[hidden] > 0).all() and (spread[~hidden] == 0).all()


def test_fill_does_not_depend_on_chunking_and_repeats_with_its_seed():
    model, data = tiny_gapflow(torch.float32)
    clips = np.concatenate([data[0], data[1], data[2]])[None].astype(np.float32)  # 72 frames
    hidden = np.zeros((1, 72, 21), dtype=bool)
    hidden[0, 3:30, 18:21] = True
    hidden[0, 50:70, 2:5] = True
    whole, _ = gap_fill(model, clips, hidden, samples=3, seed=5)
    margin = model.receptive_field + 1
    pieces, _ = gap_fill(model, clips, hidden, samples=3, seed=5, chunk_frames=2 * margin + 7)
    assert np.allclose(whole, pieces, atol=1e-4)
    again, _ = gap_fill(model, clips, hidden, samples=3, seed=5)
    other, _ = gap_fill(model, clips, hidden, samples=3, seed=6)
    assert np.array_equal(whole, again) and not np.allclose(whole, other)


def test_training_masks_hide_something_and_never_a_whole_frame():
    rng = np.random.default_rng(0)
    masks = [training_mask(rng, 80, sk.BANDAI21) for _ in range(400)]
    assert all(m.shape == (80, 21) and m.any() for m in masks)
    assert not any(m.all(-1).any() for m in masks)
    groups = {tuple(np.nonzero(m.any(0))[0]) for m in masks}
    assert len(groups) > 50  # many joint sets, not one


def test_train_gap_resumes_to_the_same_weights(tmp_path):
    from gen_fixtures import write_prepared

    from graphmoglow.gap_train import GapTrainConfig, train_gap
    from graphmoglow.gapflow_io import load_gapflow

    rng = np.random.default_rng(0)
    clips = walking_clips(12, 60, rng)
    flat = clips.reshape(-1, clips.shape[-1])
    data = tmp_path / "data"
    write_prepared(data, {"train": list(clips[:8]), "val": list(clips[8:10]), "test": list(clips[10:])},
                   flat.mean(0), flat.std(0) + 1e-3, window=40)
    kw = dict(data=str(data), steps=4, batch_size=4, eval_every=2, eval_samples=2, precision="fp32",
              model=TINY.to_dict())
    train_gap(GapTrainConfig(out=str(tmp_path / "a"), **kw))
    train_gap(GapTrainConfig(out=str(tmp_path / "b"), stop_after=2, **kw))
    summary = train_gap(GapTrainConfig(out=str(tmp_path / "b"), resume=True, **kw))
    a, _ = load_gapflow(tmp_path / "a" / "last.pt")
    b, info = load_gapflow(tmp_path / "b" / "last.pt")
    assert summary["step"] == 4 and info["step"] == 4
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    lines = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == [2, 4]


def test_an_autoregressive_checkpoint_is_refused_by_name(tmp_path):
    from gen_fixtures import tiny_model, write_checkpoint

    from graphmoglow.errors import GraphMoGlowError
    from graphmoglow.gapflow_io import load_gapflow

    model, _ = tiny_model("mg")
    write_checkpoint(tmp_path / "mg.pt", model)
    with pytest.raises(GraphMoGlowError, match="not a GapFlow"):
        load_gapflow(tmp_path / "mg.pt")


def test_reconstruct_command_fills_with_a_gapflow_and_refuses_other_procedures(tmp_path, capsys):
    from graphmoglow.cli import main
    from graphmoglow.gapflow_io import save_gapflow
    from graphmoglow.io.sequence import load_sequence, save_sequence, sequence_header

    model, data = tiny_gapflow(torch.float32)
    save_gapflow(tmp_path / "gap.pt", model, {"step": 0, "data": {"fps": 20.0}})
    src = tmp_path / "take.npz"
    clips = data.astype(np.float32)
    n, t, _ = clips.shape
    save_sequence(src, clips, np.zeros((n, t, 21), bool), np.zeros((n, t), bool), np.arange(n),
                  sequence_header("test", sk.BANDAI21, 20.0))
    out = tmp_path / "filled.npz"
    assert main(["reconstruct", "--checkpoint", str(tmp_path / "gap.pt"), "--input", str(src), "--mask", "right_arm",
                 "--gaps", "5:15", "--out", str(out)]) == 0
    seq = load_sequence(out)
    assert seq.header["procedure_run"] == "gap" and seq.header["samples_run"] == 16
    hidden3 = np.repeat(seq.hidden, 3, -1)
    assert seq.hidden[:, 5:15, 18:21].all() and not seq.hidden[:, :5].any()
    assert np.array_equal(seq.clips[..., :63][~hidden3], clips[..., :63][~hidden3])
    with np.load(out) as f:
        assert (f["fill_spread_cm"][seq.hidden] > 0).all()
    assert "per joint (cm)" in capsys.readouterr().out
    code = main(["reconstruct", "--checkpoint", str(tmp_path / "gap.pt"), "--input", str(src), "--mask", "right_arm",
                 "--procedure", "map", "--out", str(tmp_path / "x.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "GapFlow fills with --procedure gap" in err[0]
    assert not (tmp_path / "x.npz").exists()


def test_bone_fit_sets_the_takes_lengths_and_leaves_observed_values_alone():
    from graphmoglow.bone_rule import seed_bone_lengths
    from graphmoglow.reconstruction.bone_fit import fit_bones

    clips = walking_clips(2, 30, np.random.default_rng(2)).astype(np.float32)
    hidden = np.zeros((2, 30, 21), dtype=bool)
    hidden[:, 8:20, 18:21] = True  # right arm: UpperArm_R, LowerArm_R, Hand_R
    noisy = clips.copy()
    pose = noisy[..., :63].reshape(2, 30, 21, 3)
    pose[:, 8:20, 18:21] += np.random.default_rng(3).normal(0, 1.5, size=(2, 12, 3, 3))
    fitted = fit_bones(noisy, hidden, sk.BANDAI21)
    obs = ~np.repeat(hidden, 3, -1)
    assert np.array_equal(fitted[..., :63][obs], noisy[..., :63][obs]) and np.array_equal(fitted[..., 63:], noisy[..., 63:])
    target = seed_bone_lengths(clips, hidden, sk.BANDAI21)
    parent, child = np.array(sk.BANDAI21.bones).T
    p = fitted[..., :63].reshape(2, 30, 21, 3)
    length = np.linalg.norm(p[:, :, child] - p[:, :, parent], axis=-1)
    arm = [b for b, c in enumerate(child) if c in (18, 19, 20)]
    assert np.abs(length[:, 8:20][..., arm] - target[:, None, arm]).max() < 0.01  # 10 rounds: to 0.01 cm
    before = np.linalg.norm(pose[:, :, child] - pose[:, :, parent], axis=-1)
    assert np.abs(before[:, 8:20][..., arm] - target[:, None, arm]).max() > 0.5  # the noise did stretch them


def test_a_gapflow_on_the_joint_gaussian_starts_at_its_base_and_keeps_it_when_saved(tmp_path):
    from graphmoglow.gapflow_io import attach_base, load_gapflow, save_gapflow
    from graphmoglow.reconstruction.baselines import make_filler

    data = walking_clips(6, 24, np.random.default_rng(5)).astype(np.float32)
    flat = data.reshape(-1, data.shape[-1])
    cfg = GapFlowConfig(**{**TINY.to_dict(), "base": "joint_gaussian"})
    model = build_gapflow(cfg, sk.BANDAI21, flat.mean(0), flat.std(0) + 1e-3).eval()
    filler = make_filler("joint_gaussian", half_width=2, ridge_cm2=1.0).fit(list(data[:4]))
    attach_base(model, {"name": "joint_gaussian", "arrays": filler.to_arrays(compact=True)})
    hidden = np.zeros((2, 24, 21), dtype=bool)
    hidden[:, 6:14, 18:21] = True
    take = data[4:]
    fill, _ = gap_fill(model, take, hidden, samples=2, estimate="head")  # the head starts at zero
    np.testing.assert_allclose(fill, model.base_filler.fill(take, hidden), atol=1e-3)
    save_gapflow(tmp_path / "g.pt", model, {"step": 0})
    again, _ = load_gapflow(tmp_path / "g.pt")
    assert np.array_equal(gap_fill(again, take, hidden, samples=2, estimate="head")[0], fill)
