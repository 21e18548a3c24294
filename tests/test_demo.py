"""`graphmoglow demo`, the README's main job, on a folder of synthetic BVH walks (no real data)."""

from __future__ import annotations

import json

from graphmoglow import experiment
from graphmoglow.cli import main


def test_demo_runs_end_to_end_on_synthetic_bvh(tmp_path, monkeypatch):
    """Every promised output appears, the summary carries the measured numbers, and the one
    (model, setting) goes through `experiment.run_setting`."""
    from graphmoglow.io.bvh import write_bvh

    from bvh_fixtures import walker

    calls = []
    real = experiment.run_setting

    def counting(model, sequences, spec, **kw):
        calls.append(spec)
        return real(model, sequences, spec, **kw)

    monkeypatch.setattr(experiment, "run_setting", counting)
    src = tmp_path / "bvh"
    src.mkdir()
    for i in range(12):
        write_bvh(src / f"walk_{i:02d}.bvh", walker(frames=120, speed=3.0 + 0.2 * i, phase=0.5 * i))
    out = tmp_path / "demo"
    assert main(["demo", "--source", str(src), "--out", str(out), "--clips", "12", "--steps", "4", "--train"]) == 0
    assert calls == ["right_arm"]
    for name in ("summary.md", "metrics.json", "generated.npz", "reconstructed.npz", "generated.gif",
                 "generated_strip.png", "reconstructed_strip.png", "footsteps.png", "run/best.pt"):
        assert (out / name).stat().st_size > 0, name
    summary = (out / "summary.md").read_text()
    assert "reconstructed right arm: mean error" in summary and "nan" not in summary.lower()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["reconstruction"]["hidden_marker_error_cm"] > 0


def test_demo_reports_a_missing_source(tmp_path, capsys):
    assert main(["demo", "--source", str(tmp_path / "nowhere"), "--out", str(tmp_path / "d")]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_demo_with_a_given_checkpoint_skips_training(tmp_path):
    from graphmoglow.io.bvh import write_bvh

    from bvh_fixtures import walker
    from gen_fixtures import tiny_model, write_checkpoint

    src = tmp_path / "bvh"
    src.mkdir()
    for i in range(12):
        write_bvh(src / f"walk_{i:02d}.bvh", walker(frames=120, speed=3.0 + 0.2 * i, phase=0.5 * i))
    model, _ = tiny_model("stmg")
    write_checkpoint(tmp_path / "m.pt", model)
    out = tmp_path / "demo"
    assert main(["demo", "--source", str(src), "--out", str(out), "--checkpoint", str(tmp_path / "m.pt")]) == 0
    assert not (out / "run").exists() and (out / "generated.gif").stat().st_size > 0
    assert "steps" in (out / "summary.md").read_text()
    assert main(["demo", "--source", str(src), "--out", str(out), "--checkpoint", "x", "--train"]) == 2
