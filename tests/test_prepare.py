"""``graphmoglow prepare`` / ``inspect`` end to end on small synthetic BVH and npz files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graphmoglow import features as F
from graphmoglow import skeleton as S
from graphmoglow.cli import main
from graphmoglow.data import load_prepared
from graphmoglow.io.bvh import read_bvh, write_bvh
from bvh_fixtures import walker


@pytest.fixture
def bvh_dir(tmp_path):
    d = tmp_path / "bvh"
    for i in range(8):
        style = "elderly" if i % 4 == 0 else "normal"
        write_bvh(d / f"dataset-2_walk_{style}_{i:03d}.bvh", walker(150, turn_deg=0.3 * i, phase=0.4 * i))
    write_bvh(d / "dataset-2_walk_normal_short.bvh", walker(60))  # 40 frames at 20 fps
    return d


def _prepare(*args: str) -> int:
    return main(["prepare", *map(str, args)])


def test_prepare_writes_the_contract(bvh_dir, tmp_path, capsys):
    out = tmp_path / "prep"
    assert _prepare(bvh_dir, "--out", out, "--workers", "2") == 0
    data = load_prepared(out)
    meta = data.meta
    for key in ("skeleton", "fps", "units", "window", "overlap", "conventions", "mean", "std", "splits", "short_clips", "version"):
        assert key in meta
    assert data.skeleton.name == "bandai21" and data.fps == 20.0 and meta["units"] == "cm"
    assert len(data.mean) == len(data.std) == 66 and (data.std >= 1e-3).all()
    total_clips = 0
    for split in ("train", "val", "test"):
        arr = data.split(split)
        assert arr["clips"].dtype == np.float32 and arr["clips"].shape[1:] == (80, 66)
        assert arr["frames"].dtype == np.float32 and arr["frames"].shape[0] == arr["clip_lengths"].sum()
        assert arr["window_clip"].dtype == np.int64 and arr["window_start"].dtype == np.int64
        clips = data.clips(split)
        for w, c, s in zip(arr["clips"], arr["window_clip"], arr["window_start"]):
            np.testing.assert_array_equal(w, clips[c][s : s + 80])
        ds = data.window_dataset(split)
        assert len(ds) == len(arr["clips"])
        total_clips += len(clips)
    assert total_clips == 9
    assert meta["short_clips"]["count"] == 1 and "dataset-2_walk_normal_short" in sum(meta["short_clips"]["per_split"].values(), [])
    # Features + clip origin give back the FK world positions of the source file (float32 storage).
    split = next(s for s in ("train", "val", "test") if "dataset-2_walk_normal_001" in data.clip_names(s))
    i = data.clip_names(split).index("dataset-2_walk_normal_001")
    m = read_bvh(bvh_dir / "dataset-2_walk_normal_001.bvh")
    world = m.world_positions(fps=20.0)[:, [m.names.index(n) for n in S.BANDAI21.names]]
    back = F.to_world(data.clips(split)[i], data.clip_origins(split)[i])
    assert np.abs(back - world[:-1]).max() < 1e-3
    assert meta["checks"]["roundtrip_error_cm_max"] < 1e-3
    assert "train" in capsys.readouterr().out


def test_inspect_reports(bvh_dir, tmp_path, capsys):
    out = tmp_path / "prep"
    assert _prepare(bvh_dir, "--out", out, "--window", "40", "--workers", "1") == 0
    capsys.readouterr()
    assert main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "windows" in text and "UpperLeg_L-LowerLeg_L" in text and "control ranges" in text
    assert main(["inspect", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert sum(e["clips"] for e in info["splits"].values()) == 9
    assert max(b["cv_within_clip_max"] for b in info["bones"]) < 1e-5  # rigid bones survive the pipeline


def test_bad_file_aborts_without_touching_output(bvh_dir, tmp_path, capsys):
    out = tmp_path / "prep"
    assert _prepare(bvh_dir, "--out", out, "--workers", "1") == 0
    before = (out / "meta.json").read_text()
    text = (bvh_dir / "dataset-2_walk_normal_001.bvh").read_text().splitlines()
    (bvh_dir / "dataset-2_walk_normal_bad.bvh").write_text("\n".join(text[:-3]) + "\n")  # truncated
    capsys.readouterr()
    assert _prepare(bvh_dir, "--out", out, "--workers", "2") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "dataset-2_walk_normal_bad.bvh:" in err and "truncated MOTION block" in err
    assert (out / "meta.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bvh", "prep"]  # no temp folder left
    assert _prepare(bvh_dir, "--out", out, "--skip-bad", "--workers", "1") == 0
    meta = json.loads((out / "meta.json").read_text())
    assert len(meta["skipped"]) == 1 and "truncated" in meta["skipped"][0]
    assert "warning" in capsys.readouterr().err


def test_holdout_goes_to_test_only(bvh_dir, tmp_path):
    out = tmp_path / "prep"
    assert _prepare(bvh_dir, "--out", out, "--holdout", "*elderly*", "--window", "20", "--workers", "1") == 0
    data = load_prepared(out)
    assert {"dataset-2_walk_elderly_000", "dataset-2_walk_elderly_004"} <= set(data.clip_names("test"))
    assert not any("elderly" in n for n in data.clip_names("train") + data.clip_names("val"))
    assert _prepare(bvh_dir, "--out", tmp_path / "p2", "--holdout", "*nothing*", "--workers", "1") == 2


def test_npz_input_kept_or_downsampled(tmp_path):
    skel = S.EDINBURGH21
    m = walker(181)
    world = m.world_positions()[:, [m.names.index(n) for n in S.BANDAI21.names]]
    feats, _ = F.from_world(world, skel, fps=30.0)
    clips = np.stack([feats[:120], feats[30:150], feats[60:180]]).astype(np.float32)
    np.savez(tmp_path / "moglow.npz", clips=clips)
    out = tmp_path / "prep"
    assert _prepare(tmp_path / "moglow.npz", "--out", out, "--window", "40", "--split", "1,0,0", "--workers", "1") == 0
    data = load_prepared(out)
    np.testing.assert_array_equal(np.stack(data.clips("train")), clips)  # 20 fps in: untouched
    assert data.clip_names("train")[0] == "moglow_00000"
    assert _prepare(tmp_path / "moglow.npz", "--out", out, "--input-fps", "40", "--window", "20", "--split", "1,0,0") == 0
    assert load_prepared(out).clips("train")[0].shape == (59, 66)  # 120 frames at 40 fps -> 60 -> 59 features
    assert _prepare(tmp_path / "moglow.npz", "--out", out, "--input-fps", "30") == 2  # not a whole-number ratio


@pytest.mark.parametrize("args, message", [(["--window", "10"], "at least 11"), (["--overlap", "1"], "overlap"), (["--skeleton", "cmu21"], "expected and not found")])
def test_bad_options_exit_2(bvh_dir, tmp_path, capsys, args, message):
    assert _prepare(bvh_dir, "--out", tmp_path / "prep", "--workers", "1", *args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "prep").exists()


def test_eval_only_folder(bvh_dir, tmp_path, capsys):
    """--eval-only (= --split 0,0,1): every clip in test, statistics of the test clips, marked."""
    out = tmp_path / "eval"
    assert _prepare(bvh_dir, "--out", out, "--eval-only", "--workers", "1") == 0
    assert "evaluation only" in capsys.readouterr().out
    data = load_prepared(out)
    meta = data.meta
    assert meta["eval_only"] is True and meta["stats_from"] == "test" and meta["split_fractions"] == [0, 0, 1]
    assert [len(data.clip_names(s)) for s in ("train", "val", "test")] == [0, 0, 9]
    assert len(data.windows("train")) == 0 and len(data.windows("test")) > 0
    frames = data.split("test")["frames"].astype(np.float64)
    np.testing.assert_allclose(data.mean, frames.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(data.std, np.maximum(frames.std(0), 1e-3), rtol=1e-5, atol=1e-6)
    same = tmp_path / "same"
    assert _prepare(bvh_dir, "--out", same, "--split", "0,0,1", "--workers", "1") == 0
    other = json.loads((same / "meta.json").read_text())
    assert {k: v for k, v in other.items() if k != "sources"} == {k: v for k, v in meta.items() if k != "sources"}
    capsys.readouterr()
    assert _prepare(bvh_dir, "--out", tmp_path / "x", "--eval-only", "--split", "0.5,0,0.5") == 2
    assert "--eval-only means no training split; it contradicts --split 0.5,0,0.5" in capsys.readouterr().err
    assert _prepare(bvh_dir, "--out", tmp_path / "normal", "--workers", "1") == 0
    normal = load_prepared(tmp_path / "normal").meta
    assert normal["eval_only"] is False and normal["stats_from"] == "train"


def test_eval_only_folder_cannot_train_but_seeds_generation(bvh_dir, tmp_path, capsys):
    from gen_fixtures import tiny_model, write_checkpoint

    from graphmoglow.sampling import load_sequence

    out = tmp_path / "eval"
    assert _prepare(bvh_dir, "--out", out, "--eval-only", "--workers", "1") == 0
    capsys.readouterr()
    assert main(["train", "--data", str(out), "--model", "mg", "--preset", "tiny", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "train.npz" in err and "has no training windows (an evaluation-only folder" in err
    assert not (tmp_path / "run" / "last.pt").exists()
    model, _ = tiny_model("mg")
    ckpt = tmp_path / "tiny.pt"
    write_checkpoint(ckpt, model)
    gen = tmp_path / "gen.npz"
    assert main(["generate", "--checkpoint", str(ckpt), "--data", str(out), "--frames", "6", "--seeds", "3",
                 "--out", str(gen)]) == 0
    seq = load_sequence(gen)
    assert seq.clips.shape == (3, model.history + 6, 66) and np.isfinite(seq.clips).all()
    assert set(seq.header["seed_clips"]) <= set(load_prepared(out).clip_names("test"))
    assert seq.generated[:, model.history:].all() and not seq.generated[:, : model.history].any()
