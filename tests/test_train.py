"""`graphmoglow train`: tiny runs of every model, exact resume (also after kill -9),
checkpoint validation, NaN stop, configuration overrides.  Data: a random-walk fixture."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from graphmoglow import skeleton as sk
from graphmoglow.cli import main
from graphmoglow.errors import GraphMoGlowError
from graphmoglow.checkpoint import load_checkpoint
from graphmoglow.config import resolve_config
from graphmoglow.train import train

SKEL = sk.get("bandai21")
D = SKEL.pose_dim + 3


def make_prepared(d: Path, n_train: int = 24, n_val: int = 6, window: int = 16, seed: int = 0) -> Path:
    """A prepared folder of random-walk clips of one window each, around zero (so mirroring
    stays in range), written by the one fixture writer that `data.load_prepared` accepts."""
    from gen_fixtures import write_prepared

    rng = np.random.default_rng(seed)

    def clips(n):
        return np.cumsum(rng.normal(size=(n, window, D)) * 0.5, axis=1).astype(np.float32)

    tr, va = clips(n_train), clips(n_val)
    flat = tr.reshape(-1, D)
    write_prepared(d, {"train": list(tr), "val": list(va), "test": list(va)}, flat.mean(0), flat.std(0),
                   window=window)
    return d


@pytest.fixture
def data(tmp_path) -> Path:
    return make_prepared(tmp_path / "data")


def _losses(run: Path) -> list[tuple[str, str, str]]:
    with open(run / "log.csv", newline="") as f:
        return [(r["step"], r["train_nll"], r["val_nll"]) for r in csv.DictReader(f)]


def _run(model, data, out, steps, resume=False, **sets):
    mc, tc = resolve_config(model, "tiny", sets=[f"{k}={v}" for k, v in sets.items()], steps=steps)
    return train(mc, tc, data, out, resume=resume, device="cpu", progress=False)


@pytest.mark.parametrize("model", ["mg", "smg", "stmg"])
def test_tiny_training_all_models_and_checkpoint_roundtrip(model, data, tmp_path):
    res = _run(model, data, tmp_path / "run", 6)
    rows = _losses(tmp_path / "run")
    assert [r[0] for r in rows] == [str(s) for s in range(1, 7)]
    assert all(np.isfinite(float(r[1])) for r in rows)
    m, info = load_checkpoint(tmp_path / "run" / "last.pt")
    assert info["step"] == 6 and info["model_config"]["model"] == model
    assert info["skeleton"]["names"] == list(SKEL.names) and info["data"]["n_train"] == 24
    val = torch.from_numpy(np.load(data / "val.npz")["clips"])
    with torch.no_grad():
        nll = -float(m.log_prob(val).double().mean()) / m.pose_dim
    assert abs(nll - float(rows[-1][2])) < 1e-5  # same value the run logged at step 6
    assert res["best_val_nll"] <= float(rows[-1][2]) + 1e-6


def test_resume_is_exact(data, tmp_path):
    _run("stmg", data, tmp_path / "full", 6)
    _run("stmg", data, tmp_path / "part", 3)
    _run("stmg", data, tmp_path / "part", 6, resume=True)
    assert _losses(tmp_path / "full") == _losses(tmp_path / "part")


def test_resume_after_kill_9(data, tmp_path):
    run = tmp_path / "killed"
    cmd = [sys.executable, "-m", "graphmoglow", "train", "--data", str(data), "--model", "mg", "--preset", "tiny",
           "--steps", "100000", "--out", str(run), "--device", "cpu", "--no-progress", "--set", "ckpt_every=2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None:
            if (run / "last.pt").exists() and len(_losses(run)) >= 8:
                break
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    _, info = load_checkpoint(run / "last.pt")  # the checkpoint survived the kill intact
    target = info["step"] + 3
    mc, tc = resolve_config("mg", "tiny", sets=["ckpt_every=2"], steps=target)
    train(mc, tc, data, run, resume=True, device="cpu", progress=False)
    train(mc, tc, data, tmp_path / "ref", device="cpu", progress=False)
    assert _losses(run) == _losses(tmp_path / "ref")


def test_load_checkpoint_rejects_foreign_and_mismatched_files(data, tmp_path):
    _run("smg", data, tmp_path / "run", 3)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(GraphMoGlowError, match="not a graphmoglow checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"model": {}}, other)
    with pytest.raises(GraphMoGlowError, match="not a graphmoglow checkpoint"):
        load_checkpoint(other)
    ckpt = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    ckpt["model_config"]["hidden"] = 5
    torch.save(ckpt, tmp_path / "bad.pt")
    with pytest.raises(GraphMoGlowError, match="does not match"):
        load_checkpoint(tmp_path / "bad.pt")


def test_nan_loss_stops_and_keeps_last_checkpoint(data, tmp_path, monkeypatch):
    import graphmoglow.train as train_module

    run = tmp_path / "run"
    _run("mg", data, run, 3)
    before = (run / "last.pt").read_bytes()
    # A prepared split with NaN is refused when read (a damaged file), so the NaN comes from
    # the batches: every window the resumed run trains on is NaN.
    real = train_module.augment
    monkeypatch.setattr(train_module, "augment", lambda *a, **k: np.full_like(real(*a, **k), np.nan))
    with pytest.raises(GraphMoGlowError, match=r"loss is nan at step 4.*step 3\), intact"):
        _run("mg", data, run, 6, resume=True)
    assert (run / "last.pt").read_bytes() == before


def test_config_overrides_and_cli_errors(data, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[model]\nhidden = 12\n[train]\nlr = 0.002\n")
    mc, tc = resolve_config("mg", "tiny", str(cfg), ["steps=7", "flow_steps=3", "mask_fill=mean"])
    assert (mc.hidden, tc.lr, tc.steps, mc.flow_steps, mc.mask_fill) == (12, 0.002, 7, 3, "mean")
    js = tmp_path / "c.json"
    js.write_text('{"hidden": 10, "batch_size": 2}')
    mc, tc = resolve_config("stmg", "paper", str(js))
    assert (mc.hidden, tc.batch_size, mc.flow_steps, tc.steps) == (10, 2, 16, 80_000)
    with pytest.raises(GraphMoGlowError, match="unknown setting"):
        resolve_config("mg", "tiny", sets=["nonsense=1"])
    assert resolve_config("mg", "tiny", sets=["time_scale=0.2"])[1].time_scale == 0.2
    with pytest.raises(GraphMoGlowError, match="time_scale must be in"):
        resolve_config("mg", "tiny", sets=["time_scale=1.5"])
    bad = tmp_path / "bad.json"
    bad.write_text('{"hidden": ,}')
    with pytest.raises(GraphMoGlowError, match=r"bad.json:1"):
        resolve_config("mg", "tiny", str(bad))
    assert main(["train", "--data", str(tmp_path / "nowhere"), "--model", "mg", "--preset", "tiny",
                 "--out", str(tmp_path / "r")]) == 2
    assert "meta.json" in capsys.readouterr().err
    _run("mg", data, tmp_path / "r2", 2)
    with pytest.raises(GraphMoGlowError, match="different model config"):
        _run("mg", data, tmp_path / "r2", 4, resume=True, hidden=9)
    with pytest.raises(GraphMoGlowError, match="already holds a run"):
        _run("mg", data, tmp_path / "r2", 4)


@pytest.mark.parametrize("schedule", ["noam", "cosine"])
def test_time_budget_stops_with_a_final_checkpoint(data, tmp_path, schedule):
    # A 6-second budget on a run of "100000" steps: it stops at the budget (Noam) or at the
    # length fixed from its first steps' speed (cosine, whose schedule then ends with the run),
    # with a final validation and a checkpoint that says the run is complete.
    from graphmoglow.train import lr_factor

    mc, tc = resolve_config("mg", "tiny", sets=[f"schedule={schedule}", "time_budget_min=0.1"], steps=100_000)
    out = train(mc, tc, data, tmp_path / "run", device="cpu", progress=False)
    ckpt = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert 0 < out["step"] < 100_000 and ckpt["step"] == out["step"] == ckpt["train_config"]["steps"]
    assert out["wall_s"] < 6.0 + 6.0  # the budget, plus at most one step, validation and saving
    assert _losses(tmp_path / "run")[-1][2] != ""  # validated at the end
    if schedule == "cosine":  # the schedule sized to the fixed length ends at the floor
        fixed = type(tc)(**ckpt["train_config"])
        assert lr_factor(fixed.steps - 1, fixed) == pytest.approx(tc.lr_floor / tc.lr, rel=1e-3)


def test_shorter_training_window_cuts_the_same_clips_and_keeps_validation(data, tmp_path):
    # Clips of 16 frames, the folder's window 16: window=12 cuts 2 windows per clip (stride
    # 6, the last one flush with the end), trains on them, validates on the folder's
    # 16-frame windows, and refuses a window that does not exceed the history.
    from graphmoglow.data import load_prepared

    d = load_prepared(data)
    assert len(d.window_dataset("train")) == 24 and len(d.window_dataset("train", 12)) == 48
    assert d.window_dataset("train", 12)[1].shape == (12, D)
    _run("stmg", data, tmp_path / "w12", 3, window=12)
    _, info = load_checkpoint(tmp_path / "w12" / "last.pt")
    assert info["data"]["window"] == 12 and info["data"]["val_window"] == 16
    assert info["data"]["n_train"] == 48 and info["data"]["n_val"] == 6
    with pytest.raises(GraphMoGlowError, match="--resume with a different window"):
        _run("stmg", data, tmp_path / "w12", 6, resume=True)
    _run("stmg", data, tmp_path / "w12", 6, resume=True, window=12)
    with pytest.raises(GraphMoGlowError, match="more than history"):
        resolve_config("mg", "tiny", sets=["window=10"])


def test_a_budget_never_lengthens_a_run(data, tmp_path):
    # The cpu preset pairs a cosine schedule with a 30-minute budget; asking it for 45 steps
    # (past the 40 the budget times) must train 45, not what would fit in 30 minutes.
    mc, tc = resolve_config("mg", "tiny", sets=["schedule=cosine", "time_budget_min=30", "eval_every=100"], steps=45)
    out = train(mc, tc, data, tmp_path / "run", device="cpu", progress=False)
    assert out["step"] == 45
    assert torch.load(tmp_path / "run" / "last.pt", weights_only=True)["train_config"]["steps"] == 45


def test_exclude_leaves_the_named_clips_out_of_training_and_validation(data, tmp_path):
    # train.exclude=TEXT (the out-of-content study): no window of a clip whose name holds TEXT is
    # trained or validated on; the other windows are the same, in the same order; resume keeps it.
    from graphmoglow.data import load_prepared

    d = load_prepared(data)
    full, kept = d.window_dataset("train"), d.window_dataset("train", None, "train1")  # train1, train10-19
    assert len(full) == 24 and len(kept) == 13
    names = d.clip_names("train")
    assert all("train1" not in names[c] for c in kept.index.window_clip)
    others = [i for i, c in enumerate(full.index.window_clip) if "train1" not in names[c]]
    assert np.array_equal(kept.batch(range(len(kept))), full.batch(others))
    _run("mg", data, tmp_path / "ex", 2, exclude="train1")
    _, info = load_checkpoint(tmp_path / "ex" / "last.pt")
    assert info["data"]["n_train"] == 13 and info["data"]["n_val"] == 6
    with pytest.raises(GraphMoGlowError, match="--resume with a different exclude"):
        _run("mg", data, tmp_path / "ex", 4, resume=True)


def test_a_reversed_direction_run_trains_and_validates_on_reversed_windows(data, tmp_path):
    # train.direction=reversed: every training window is time-reversed (with the true step into
    # its first frame), and so is every validation window; resume keeps the direction.
    from graphmoglow.batches import augment
    from graphmoglow.config import TrainConfig
    from graphmoglow.data import load_prepared
    from graphmoglow.features import reverse, split
    from graphmoglow.batches import validation_windows as _val_subset

    d = load_prepared(data)
    ds = d.window_dataset("train")
    idx = np.arange(6)
    cfg = TrainConfig(direction="reversed", mirror=False, reverse=False, noise_cm=0.0)
    got = augment(ds, idx, 0, cfg, SKEL)
    for b, i in enumerate(idx):
        x = ds.with_frame_before(int(i))
        want = reverse(x[1:], before=split(x[0])[1]) if len(x) > ds.index.window else reverse(x)
        np.testing.assert_array_equal(got[b], want)
    val = d.window_dataset("val")
    np.testing.assert_array_equal(_val_subset(val, 0, "reversed"), np.stack([reverse(v) for v in val.batch(range(len(val)))]))
    _run("mg", data, tmp_path / "rev", 2, direction="reversed")
    m, info = load_checkpoint(tmp_path / "rev" / "last.pt")
    rev_val = torch.from_numpy(_val_subset(val, 0, "reversed"))
    with torch.no_grad():
        nll = -float(m.log_prob(rev_val).double().mean()) / m.pose_dim
    assert abs(nll - float(_losses(tmp_path / "rev")[-1][2])) < 1e-5  # validated on the reversed windows
    with pytest.raises(GraphMoGlowError, match="--resume with a different direction"):
        _run("mg", data, tmp_path / "rev", 4, resume=True)
    with pytest.raises(GraphMoGlowError, match="unknown direction"):
        _run("mg", data, tmp_path / "bad", 1, direction="sideways")


def test_init_starts_a_fresh_run_from_a_checkpoints_weights(data, tmp_path):
    # train.init=CKPT: the weights of CKPT (ActNorm included), a fresh optimiser and schedule; a
    # checkpoint of another model config is refused.
    _run("mg", data, tmp_path / "a", 3)
    base = torch.load(tmp_path / "a" / "last.pt", weights_only=True)["model"]
    _run("mg", data, tmp_path / "b", 1, init=str(tmp_path / "a" / "last.pt"), lr=0.0)  # one step that moves nothing
    got = torch.load(tmp_path / "b" / "last.pt", weights_only=True)
    assert got["step"] == 1 and all(torch.equal(base[k], got["model"][k]) for k in base)
    assert _losses(tmp_path / "b")[0][2] == _losses(tmp_path / "a")[-1][2]  # its validation = a's last
    with pytest.raises(GraphMoGlowError, match="init from a different model config"):
        _run("stmg", data, tmp_path / "c", 1, init=str(tmp_path / "a" / "last.pt"))
    with pytest.raises(GraphMoGlowError, match=r"\(hidden differ\)"):
        _run("mg", data, tmp_path / "d", 1, init=str(tmp_path / "a" / "last.pt"), hidden=12)
    # A dropout shapes no weight: the run starts from the same weights and keeps its own rate.
    _run("mg", data, tmp_path / "e", 1, init=str(tmp_path / "a" / "last.pt"), lr=0.0, history_dropout=0.0)
    got = torch.load(tmp_path / "e" / "last.pt", weights_only=True)
    assert all(torch.equal(base[k], got["model"][k]) for k in base)
    assert got["model_config"]["history_dropout"] == 0.0
