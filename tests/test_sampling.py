"""Tests for graphmoglow.sampling: batched generation, determinism, masks, seeds, sequence files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.sampling import cut_seeds, generate, load_sequence, save_sequence

from gen_fixtures import tiny_model
from motion_fixtures import walking_clips


@pytest.mark.parametrize("kind", ["mg", "smg", "stmg"])
def test_generate_shapes_seed_and_controls(kind, rng):
    model, data = tiny_model(kind)
    h = model.history
    seeds = data[:3, :h]
    controls = data[:3, h : h + 6, -3:]
    out = generate(model, seeds, controls, frames=6, samples=2, seed=5)
    assert out["clips"].shape == (6, h + 6, 66) and out["clips"].dtype == np.float32
    assert np.isfinite(out["clips"]).all()
    assert out["seed_index"].tolist() == [0, 0, 1, 1, 2, 2]
    assert np.array_equal(out["clips"][:, :h], seeds[out["seed_index"]])  # real seed frames kept
    assert np.array_equal(out["clips"][:, h:, -3:], controls[out["seed_index"]])
    assert out["generated"][:, h:].all() and not out["generated"][:, :h].any()
    again = generate(model, seeds, controls, frames=6, samples=2, seed=5)
    assert np.array_equal(out["clips"], again["clips"])  # same seed, same output
    other = generate(model, seeds, controls, frames=6, samples=2, seed=6)
    assert not np.allclose(out["clips"][:, h:], other["clips"][:, h:])
    # two samples of the same seed differ
    assert not np.allclose(out["clips"][0, h:], out["clips"][1, h:])


def test_generate_matches_step_by_step_and_temperature(rng):
    model, data = tiny_model("mg")
    h = model.history
    seeds, controls = data[:2, :h], data[:2, h : h + 3, -3:]
    out = generate(model, seeds, controls, frames=3, seed=1, temperature=0.0)
    # temperature 0 = the flow's mode path: identical whatever the seed
    out2 = generate(model, seeds, controls, frames=3, seed=99, temperature=0.0)
    assert np.array_equal(out["clips"], out2["clips"])
    # reproduce the first generated frame by hand
    with torch.no_grad():
        state = model.initial_state(2)
        pose, _ = model.sample_step(torch.from_numpy(seeds), torch.from_numpy(controls[:, 0]), state, 1.0, None,
                                    torch.zeros(2, 63))
    np.testing.assert_allclose(out["clips"][:, h, :63], pose.numpy(), rtol=1e-5, atol=1e-5)


def test_hidden_seed_markers_do_not_leak(rng):
    model, data = tiny_model("smg")
    h = model.history
    seeds, controls = data[:2, :h].copy(), data[:2, h : h + 4, -3:]
    mask = np.zeros((2, h, 21), bool)
    mask[:, :, [18, 19, 20]] = True
    a = generate(model, seeds, controls, frames=4, mask=mask, seed=3)
    changed = seeds.copy()
    changed[:, :, 18 * 3 : 21 * 3] += 50.0  # move the hidden arm far away
    b = generate(model, changed, controls, frames=4, mask=mask, seed=3)
    assert np.array_equal(a["clips"][:, h:], b["clips"][:, h:])
    assert a["mask"][:, :h, 18:21].all() and not a["mask"][:, h:].any()
    c = generate(model, changed, controls, frames=4, seed=3)  # unmasked: the arm matters
    assert not np.allclose(c["clips"][:, h:], b["clips"][:, h:])
    with pytest.raises(GraphMoGlowError, match="mask has shape"):
        generate(model, seeds, controls, frames=4, mask=mask[:, :2])


def test_cut_seeds_windows_skips_and_reuse(rng):
    clips = [walking_clips(1, n, rng)[0] for n in (5, 30, 12, 25)]
    s = cut_seeds(clips, 12, None, np.zeros((4, 3)), ["a", "b", "c", "d"])
    # windows: first of b, c, d, then second of b, d
    assert [(n, int(st)) for n, st in zip(s.names, s.start)] == [("b", 0), ("c", 0), ("d", 0), ("b", 12), ("d", 12)]
    assert s.report["clips_too_short"] == 1 and s.report["seeds_reused"] == 0
    assert np.array_equal(s.windows[3], clips[1][12:24])
    more = cut_seeds(clips, 12, 7)
    assert more.report["seeds_reused"] == 2 and more.names[5] == "1"
    with pytest.raises(GraphMoGlowError, match="no clip has the 40 frames"):
        cut_seeds(clips, 40, None, source="x")


def test_origin_of_later_windows_follows_the_clip(rng):
    from graphmoglow.features import to_world

    clip = walking_clips(1, 24, rng, turn=0.1)[0]
    s = cut_seeds([clip], 12, None, np.array([[10.0, -5.0, 0.3]]))
    whole = to_world(clip[None].astype(np.float64), np.array([[10.0, -5.0, 0.3]]))[0]
    part = to_world(s.windows[1:2].astype(np.float64), s.origin[1:2])[0]
    np.testing.assert_allclose(part, whole[12:24], atol=1e-3)


def test_sequence_file_round_trip(tmp_path, rng):
    clips = walking_clips(2, 7, rng)
    mask = np.zeros((2, 7, 21), bool)
    mask[1, 2, 3] = True
    gen = np.zeros((2, 7), bool)
    gen[:, 4:] = True
    path = tmp_path / "s.npz"
    save_sequence(path, clips, mask, gen, np.array([0, 0]), {"fps": 30.0, "seed": 1}, ground_truth=clips)
    seq = load_sequence(path)
    assert np.array_equal(seq.clips, clips) and np.array_equal(seq.mask, mask)
    assert seq.fps == 30.0 and seq.header["seed"] == 1 and seq.ground_truth is not None
    plain = tmp_path / "p.npz"
    c = clips.copy()
    c[0, 1, :3] = np.nan
    np.savez(plain, clips=c)
    seq = load_sequence(plain)
    assert seq.mask[0, 1, 0] and seq.mask.sum() == 1 and seq.header == {}
    with pytest.raises(ValueError):
        save_sequence(path, clips, mask[:, :3], gen, np.array([0, 0]), {})
    assert json.loads(str(np.load(path)["header"]))["fps"] == 30.0  # old file intact


def test_generate_command(tmp_path, rng, capsys):
    from gen_fixtures import write_checkpoint, write_prepared

    from graphmoglow.cli import main

    model, data = tiny_model("stmg")
    ckpt = tmp_path / "m.pt"
    write_checkpoint(ckpt, model)
    clips = [walking_clips(1, n, rng)[0] for n in (8, 20, 30)]
    flat = np.concatenate(clips)
    write_prepared(tmp_path / "prep", {"test": clips}, flat.mean(0), flat.std(0) + 1e-3)
    out = tmp_path / "g.npz"
    args = ["generate", "--checkpoint", str(ckpt), "--data", str(tmp_path / "prep"), "--frames", "12",
            "--samples", "2", "--mask", "random4", "--seed", "3", "--out", str(out)]
    assert main(args) == 0
    msg = capsys.readouterr().out
    assert "clips too short: 1 of 3" in msg and "4 sequences x 12 frames (2 seeds x 2 samples)" in msg
    seq = load_sequence(out)
    h = model.history
    assert seq.clips.shape == (4, h + 12, 66) and np.isfinite(seq.clips).all()
    assert (seq.mask[:, :h].sum(-1) == 4).all() and not seq.mask[:, h:].any()
    assert seq.ground_truth is not None and np.array_equal(seq.ground_truth[:, :h], seq.clips[:, :h])
    assert seq.header["seed"] == 3 and seq.header["mask_fill"] == "zero" and seq.header["skeleton"]["name"] == "bandai21"
    assert seq.header["seeds"]["clips_too_short"] == 1
    first = seq.clips.copy()
    assert main(args) == 0
    assert np.array_equal(load_sequence(out).clips, first)  # same seed, same output
    circ = tmp_path / "c.npz"
    assert main(["generate", "--checkpoint", str(ckpt), "--data", str(tmp_path / "prep"), "--frames", "40",
                 "--control", "circle:200", "--out", str(circ)]) == 0
    seq = load_sequence(circ)
    assert seq.clips.shape == (3, h + 40, 66) and seq.ground_truth is None  # synthetic: every clip seeds once
    np.testing.assert_allclose(seq.clips[:, h + 1 :, -1], 140 / 20 / 200, rtol=1e-3)
    assert main(["generate", "--checkpoint", str(ckpt), "--data", str(tmp_path / "prep"), "--frames", "400",
                 "--out", str(tmp_path / "x.npz")]) == 2
    assert "no clip has the" in capsys.readouterr().err
    assert main(["generate", "--checkpoint", str(ckpt), "--data", str(tmp_path / "prep"), "--mask", "tail",
                 "--out", str(tmp_path / "x.npz")]) == 2
    assert "unknown group or joint 'tail'" in capsys.readouterr().err


def test_prepared_split_takes_skeleton_and_fps_from_meta(tmp_path, rng):
    """A header-less prepared split reads its skeleton and fps from the folder's meta.json."""
    import json

    from graphmoglow.sampling import load_sequence
    from gen_fixtures import write_prepared
    from motion_fixtures import walking_clips

    clips = walking_clips(3, 30, rng)
    flat = clips.reshape(-1, 66)
    write_prepared(tmp_path / "prep", {"test": clips}, flat.mean(0), flat.std(0) + 1e-3, fps=25.0)
    seq = load_sequence(tmp_path / "prep" / "test.npz")
    assert seq.skeleton().name == "bandai21" and seq.fps == 25.0
    (tmp_path / "prep" / "meta.json").write_text(json.dumps({"unrelated": 1}))
    assert load_sequence(tmp_path / "prep" / "test.npz").skeleton().name == "edinburgh21"


def test_load_sequence_rejects_a_plain_npy_file(tmp_path):
    import numpy as np
    import pytest

    from graphmoglow.errors import InputFileError
    from graphmoglow.sampling import load_sequence

    path = tmp_path / "clips.npy"
    np.save(path, np.zeros((2, 10, 66), np.float32))
    with pytest.raises(InputFileError, match="not an npz archive"):
        load_sequence(path)
