"""Tests for graphmoglow.io.sequence: the sequence-file format, its defaults and the header builder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from graphmoglow.errors import InputFileError
from graphmoglow.io.sequence import FALLBACK_FPS, load_sequence, save_sequence, sequence_header
from graphmoglow.skeleton import BANDAI21

from gen_fixtures import tiny_model
from motion_fixtures import walking_clips


def test_sequence_file_round_trip(tmp_path, rng):
    clips = walking_clips(2, 7, rng)
    mask = np.zeros((2, 7, 21), bool)
    mask[1, 2, 3] = True
    gen = np.zeros((2, 7), bool)
    gen[:, 4:] = True
    path = tmp_path / "s.npz"
    save_sequence(path, clips, mask, gen, np.array([0, 0]), {"fps": 30.0, "seed": 1}, ground_truth=clips)
    seq = load_sequence(path)
    assert np.array_equal(seq.clips, clips) and np.array_equal(seq.hidden, mask)
    assert seq.fps == 30.0 and seq.header["seed"] == 1 and seq.ground_truth is not None
    plain = tmp_path / "p.npz"
    c = clips.copy()
    c[0, 1, :3] = np.nan
    np.savez(plain, clips=c)
    seq = load_sequence(plain)
    assert seq.hidden[0, 1, 0] and seq.hidden.sum() == 1 and seq.header == {}
    with pytest.raises(ValueError):
        save_sequence(path, clips, mask[:, :3], gen, np.array([0, 0]), {})
    assert json.loads(str(np.load(path)["header"]))["fps"] == 30.0  # old file intact


def test_prepared_split_takes_skeleton_and_fps_from_meta(tmp_path, rng):
    """A header-less prepared split reads its skeleton and fps from the folder's meta.json."""

    from gen_fixtures import write_prepared

    clips = walking_clips(3, 30, rng)
    flat = clips.reshape(-1, 66)
    write_prepared(tmp_path / "prep", {"test": clips}, flat.mean(0), flat.std(0) + 1e-3, fps=25.0)
    seq = load_sequence(tmp_path / "prep" / "test.npz")
    assert seq.skeleton().name == "bandai21" and seq.fps == 25.0
    (tmp_path / "prep" / "meta.json").write_text(json.dumps({"unrelated": 1}))
    assert load_sequence(tmp_path / "prep" / "test.npz").skeleton().name == "edinburgh21"


def test_load_sequence_rejects_a_plain_npy_file(tmp_path):


    path = tmp_path / "clips.npy"
    np.save(path, np.zeros((2, 10, 66), np.float32))
    with pytest.raises(InputFileError, match="not an npz archive"):
        load_sequence(path)


def test_defaults_of_a_plain_npz(tmp_path, rng):
    """A bare clips array reads with one seed window per row, the fallback fps and no frame generated."""
    path = tmp_path / "bare.npz"
    np.savez(path, clips=walking_clips(3, 5, rng))
    seq = load_sequence(path)
    assert seq.seed_index.tolist() == [0, 1, 2] and not seq.generated.any() and not seq.hidden.any()
    assert seq.fps == FALLBACK_FPS == 20.0 and seq.skeleton().name == "edinburgh21"


def test_sequence_header_records_model_checkpoint_and_extras(tmp_path):
    model, _ = tiny_model("stmg")
    head = sequence_header("generate", BANDAI21, 25.0, model=model, checkpoint=Path("m.pt"), seed=3,
                           settings={"frames": 7}, source="here")
    assert head["command"] == "generate" and head["checkpoint"] == str(Path("m.pt").resolve())
    assert head["model"] == "stmg" and head["mask_fill"] == "mean" and head["history"] == model.history
    assert head["settings"] == {"frames": 7} and head["seed"] == 3 and head["source"] == "here"
    assert head["skeleton"] == BANDAI21.to_dict() and head["fps"] == 25.0
    assert json.loads(json.dumps(head)) == head  # JSON-ready
    bare = sequence_header("reproduce", BANDAI21, 20.0, mask="right_arm")
    assert set(bare) == {"command", "skeleton", "fps", "mask"}


def test_bad_seed_index_is_a_one_line_error(tmp_path, rng):
    path = tmp_path / "bad.npz"
    np.savez(path, clips=walking_clips(2, 5, rng), seed_index=np.arange(3))
    with pytest.raises(InputFileError, match="seed_index has shape"):
        load_sequence(path)
