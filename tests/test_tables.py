"""`graphmoglow.tables`: evaluate results -> typed summaries -> the report's markdown rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graphmoglow.evaluate import evaluate_sequences
from graphmoglow.skeleton import BANDAI21
from graphmoglow.tables import (GridResults, ModelRow, ReportRun, SettingRow, fmt, report_markdown,
                                summarize)

from motion_fixtures import walking_clips


def test_fmt_cells():
    assert fmt(None) == "-"
    assert fmt(float("inf")) == "inf" and fmt(float("nan")) == "inf"
    assert fmt(3) == "3" and fmt(np.int64(7)) == "7"
    assert fmt(1.23456) == "1.23" and fmt(1.23456, 3) == "1.235" and fmt(199.4, 0) == "199"
    assert fmt(123456.0) == "1.23e+05"


def test_summarize_keeps_what_the_tables_need(rng):
    clips = walking_clips(4, 30, rng)
    plain = summarize(evaluate_sequences(clips, clips, BANDAI21, 20.0))
    assert "diversity_cm" not in plain and "hidden_marker_error_cm" not in plain
    assert len(plain["curve_v"]) == len(plain["curve_count"]) == len(plain["robust_curve_count"])
    assert plain["bone_rmse_cm"] >= 0 and plain["f_est"] >= plain["curve_count"][0]
    with_div = summarize(evaluate_sequences(clips, clips, BANDAI21, 20.0, seed_index=np.array([0, 0, 1, 1])))
    assert with_div["diversity_cm"] > 0


def _summary(f_est: float, rmse: float) -> dict:
    return {"f_est": f_est, "v_tol_95": 120.0, "step_mean_s": 0.4, "step_std_s": 0.1, "robust_f_est": f_est - 1,
            "robust_v_tol_95": 130.0, "robust_step_mean_s": 0.5, "robust_step_std_s": 0.2,
            "bone_rmse_cm": rmse, "bone_std_cm": 0.5, "skate_cm_s": 12.25,
            "curve_v": [0.0, 1.0], "curve_count": [0.0, f_est], "robust_curve_count": [0.0, f_est - 1]}


def test_report_markdown_rows():
    rec = {"hidden_marker_error_cm": 4.5, "bone_rmse_cm": 0.25, "bone_std_cm": 0.125, "per_joint_cm": {},
           "seconds": 1.5, "changed_outside_mask": 0}
    rows = {("mg", "none"): SettingRow(_summary(6.0, 3.0) | {"seconds": 2.0, "finite": True}),
            ("mg", "right_arm"): SettingRow(_summary(5.0, 2.0) | {"seconds": 2.0, "finite": True},
                                            {"paper": rec, "fill_best": rec | {"changed_outside_mask": 2},
                                             "map": rec | {"hidden_marker_error_cm": 1.25}})}
    grid = GridResults({"-": "none", "RA": "right_arm"}, ["mg"], _summary(3.0, 0.5),
                       {"walk": _summary(3.0, 0.5) | {"n": 4}}, {"mg": {"walk": _summary(4.0, 1.0) | {"n": 4}}},
                       rows, {"right_arm": {"linear": rec}})
    run = ReportRun("tiny", Path("data"), {"seeds": 4}, 4, 12, 2, 90.0)
    text = report_markdown(run, [ModelRow("mg", 6, 60_000, 0.7, {"nats_per_dim": 0.75, "bits_per_frame": 63.4})],
                           grid, {"footsteps -": "figures/footsteps_none.png"})
    lines = text.splitlines()
    assert lines[0] == "# graphmoglow reproduce — preset `tiny`"
    assert "Wall time 1.5 min" in text and "with 2 candidates per frame" in text
    assert "| MG | 6 | 0.06M | 0.700 | 0.750 | 63.4 |" in lines
    assert "| - | GT | 3.00 | 120 | 0.400 | 0.100 | 2.00 | 130 | 0.500 | 0.200 | 12.2 |" in lines
    assert "| walk | 4 | 3.00 / 120 / 130 | 4.00 / 120 / 130 |" in lines
    # No reconstruction without hidden markers; fill_mean missing -> "-" cells; map last.
    assert "| - | MG | 3.000 | 0.500 | - | - | - | - | - | - | - | - | - |" in lines
    assert "| RA | MG | 2.000 | 0.500 | 0.250 | 0.125 | 4.50 | 4.50 | 0.250 | - | - | 1.25 | 0.250 |" in lines
    assert "| RA | linear | 4.50 | 0.250 | 0.125 |" in lines
    # changed outside mask sums every reconstruction of the row.
    assert "| RA | MG | - | True | 2.0 | 1.5 | 1.5 | 2 |" in lines
    assert "| - | MG | - | True | 2.0 | - | - | - |" in lines
    assert lines[-1] == "![footsteps -](figures/footsteps_none.png)"
