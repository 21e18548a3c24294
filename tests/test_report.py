"""reproduce / demo plumbing on a tiny synthetic prepared set (seconds): the grid runs end to
end, writes every table row and figure, resumes from its cache and is deterministic."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graphmoglow.cli import main
from graphmoglow.report import SETTINGS, reproduce

from gen_fixtures import write_prepared
from motion_fixtures import walking_clips


@pytest.fixture
def prepared(tmp_path, rng):
    splits = {"train": walking_clips(12, 40, rng), "val": walking_clips(4, 40, rng), "test": walking_clips(5, 40, rng)}
    flat = splits["train"].reshape(-1, 66)
    write_prepared(tmp_path / "prep", splits, flat.mean(0), flat.std(0) + 1e-3, window=24)
    return tmp_path / "prep"


def test_reproduce_tiny_grid_resumes_and_is_deterministic(prepared, tmp_path):
    out = tmp_path / "report"
    path = reproduce(prepared, "tiny", out, n_sequences=4, frames=12, candidates=2, models=("mg", "stmg"))
    text = path.read_text()
    for label in SETTINGS:
        for model in ("MG", "STMG"):
            assert f"| {label} | {model} |" in text
    assert "| - | GT |" in text and "| RA | gaussian |" in text
    assert (out / "figures" / "footsteps_right_arm.png").stat().st_size > 0
    first = json.loads((out / "cache" / "stmg_right_arm_rec_paper.json").read_text())
    assert np.isfinite(first["hidden_marker_error_cm"]) and first["hidden_marker_error_cm"] > 0
    # A second run reuses the runs and the cache (nothing retrained), with the same tables.
    mtime = (out / "runs" / "mg" / "best.pt").stat().st_mtime
    again = reproduce(prepared, "tiny", out, n_sequences=4, frames=12, candidates=2, models=("mg", "stmg"))
    assert (out / "runs" / "mg" / "best.pt").stat().st_mtime == mtime
    def strip(s):  # everything but wall times (the tables of numbers)
        s = s.split("## Beyond the paper")[0]
        return [ln for ln in s.splitlines() if "Wall time" not in ln]

    assert strip(again.read_text()) == strip(text)
    # From scratch elsewhere: the same numbers (seeded end to end).
    fresh = reproduce(prepared, "tiny", tmp_path / "fresh", n_sequences=4, frames=12, candidates=2,
                      models=("mg", "stmg"))
    assert strip(fresh.read_text()) == strip(text)


def test_reproduce_rejects_unknown_model_and_foreign_run(prepared, tmp_path, capsys):
    assert main(["reproduce", "--data", str(prepared), "--out", str(tmp_path / "r"), "--models", "mg,xx"]) == 2
    assert "unknown model" in capsys.readouterr().err
    out = tmp_path / "r2"
    reproduce(prepared, "tiny", out, n_sequences=2, frames=12, candidates=1, models=("mg",))
    # The same folder with another architecture must not silently reuse the old run.
    code = main(["reproduce", "--data", str(prepared), "--preset", "tiny", "--out", str(out), "--models", "mg",
                 "--sequences", "2", "--frames", "12", "--set", "hidden=12"])
    assert code == 2
    assert "another model config" in capsys.readouterr().err


def test_demo_runs_end_to_end_on_synthetic_bvh(tmp_path):
    """The README's main job, on a folder of synthetic BVH walks (no real data): every
    promised output appears and the summary carries the measured numbers."""
    from graphmoglow.io.bvh import write_bvh

    from bvh_fixtures import walker

    src = tmp_path / "bvh"
    src.mkdir()
    for i in range(12):
        write_bvh(src / f"walk_{i:02d}.bvh", walker(frames=120, speed=3.0 + 0.2 * i, phase=0.5 * i))
    out = tmp_path / "demo"
    assert main(["demo", "--source", str(src), "--out", str(out), "--clips", "12", "--steps", "4"]) == 0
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
