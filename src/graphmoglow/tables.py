"""The experiment's results as types, and the markdown report made from them (Tables I, II).

Sits between `graphmoglow.experiment`, which computes the numbers and caches them as JSON,
and report.md: the cached rows are the JSON-ready summaries typed here (`MotionSummary`,
`ReconstructionSummary`), one (model, setting) pair is a `SettingRow`, the whole grid a
`GridResults`, and `report_markdown` turns a `ReportRun`, its `ModelRow`s, the grid and the
figure list into the report's text.  Nothing here computes a metric.

Units: cm, cm/s, seconds, nats per pose dimension, bits per frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence, TypedDict

import numpy as np


class MotionSummary(TypedDict, total=False):
    """The numbers a table row needs from one `evaluate_sequences` result (see `summarize`).

    Footsteps of MoGlow's definition (``f_est`` per sequence, ``v_tol_95`` cm/s, step mean /
    std s) and of the robust one (``robust_*``), the curves behind them (``curve_v`` cm/s,
    ``curve_count``, ``robust_curve_count``), bone-length RMSE / std (cm), foot skating (cm/s);
    ``diversity_cm`` when the result has diversity, ``hidden_marker_error_cm`` when it has
    that.  Added by the experiment: ``seconds`` (generation wall time) and ``finite`` (all
    generated values finite) for a generation, ``n`` (sequences) for a per-content row.
    """

    f_est: float
    v_tol_95: float | None
    step_mean_s: float | None
    step_std_s: float | None
    robust_f_est: float
    robust_v_tol_95: float | None
    robust_step_mean_s: float | None
    robust_step_std_s: float | None
    bone_rmse_cm: float
    bone_std_cm: float
    skate_cm_s: float
    skate_cm_s: float
    curve_v: list[float]
    curve_count: list[float]
    robust_curve_count: list[float]
    diversity_cm: float | None
    hidden_marker_error_cm: float
    seconds: float
    finite: bool
    n: int


class ReconstructionSummary(TypedDict, total=False):
    """Metrics of reconstructed history frames against the truth (the frames with holes):
    the hidden-marker error (cm, mean over hidden entries, and per joint name), bone-length
    RMSE / std (cm) and foot skate (cm/s) of `metrics.reconstruction.reconstruction_scores`; for a
    model's reconstruction also ``seconds`` (wall time) and ``changed_outside_mask`` (entries
    changed where nothing was hidden: must be 0)."""

    hidden_marker_error_cm: float
    bone_rmse_cm: float
    bone_std_cm: float
    skate_cm_s: float
    per_joint_cm: dict[str, float]
    seconds: float
    changed_outside_mask: int


#: The keys of a `ReconstructionSummary` that are metrics (not timing or integrity checks).
RECONSTRUCTION_METRICS = ("hidden_marker_error_cm", "bone_rmse_cm", "bone_std_cm", "per_joint_cm")


def summarize(metrics: Mapping[str, Any]) -> MotionSummary:
    """The `MotionSummary` of an `evaluate.evaluate_sequences` result."""
    fs, bones = metrics["footsteps"], metrics["bones"]
    out: MotionSummary = {
        "f_est": fs["f_est"], "v_tol_95": fs["v_tol_95"], "step_mean_s": fs["step_mean_s"],
        "step_std_s": fs["step_std_s"],
        "robust_f_est": fs["robust"]["f_est"], "robust_v_tol_95": fs["robust"]["v_tol_95"],
        "robust_step_mean_s": fs["robust"]["step_mean_s"], "robust_step_std_s": fs["robust"]["step_std_s"],
        "bone_rmse_cm": bones["rmse_cm"], "bone_std_cm": bones["std_cm"],
        "skate_cm_s": metrics["foot_skating"]["mean_speed_cm_s"],
        "curve_v": fs["curve"]["v_tol"], "curve_count": fs["curve"]["count"],
        "robust_curve_count": fs["robust"]["curve"]["count"],
    }
    if metrics.get("diversity"):
        out["diversity_cm"] = metrics["diversity"].get("mean_pairwise_cm")
    if "hidden_marker_error_cm" in metrics:
        out["hidden_marker_error_cm"] = metrics["hidden_marker_error_cm"]
    return out


@dataclass(frozen=True)
class SettingRow:
    """One model under one missing-marker setting: its generation and, when markers were
    hidden, its reconstructions by procedure tag (``paper``, ``fill_best``, ``fill_mean``, ``map``)."""

    generation: MotionSummary
    reconstructions: dict[str, ReconstructionSummary] = field(default_factory=dict)


@dataclass(frozen=True)
class ModelRow:
    """A trained model: name, training steps, parameter count, best validation NLL
    (nats/dim) and the test NLL (`metrics.errors.dataset_nll`'s dict)."""

    name: str
    steps: int
    parameters: int
    best_val_nll: float | None
    test_nll: Mapping[str, Any]


@dataclass(frozen=True)
class GridResults:
    """Every number of the grid.

    Arguments:
        settings: table label -> ``--mask`` setting, in table order.
        models: model names, in table order.
        ground_truth: the real future frames through the same metrics.
        ground_truth_by_content: the same per content (walk, turns, ...), with ``n``.
        by_content: model -> content -> its generation with a complete history, with ``n``.
        rows: (model, setting) -> `SettingRow`.
        baselines: setting -> baseline name -> its reconstruction, in table order.
    """

    settings: Mapping[str, str]
    models: Sequence[str]
    ground_truth: MotionSummary
    ground_truth_by_content: Mapping[str, MotionSummary]
    by_content: Mapping[str, Mapping[str, MotionSummary]]
    rows: Mapping[tuple[str, str], SettingRow]
    baselines: Mapping[str, Mapping[str, ReconstructionSummary]]


@dataclass(frozen=True)
class ReportRun:
    """What the report's header states: preset, data folder, the seed windows' report
    (`sampling.cut_seeds`), sequences x frames, fill candidates, wall time (s)."""

    preset: str
    data_dir: Path
    seed_report: Mapping[str, Any]
    n_sequences: int
    frames: int
    candidates: int
    wall_s: float


def fmt(x: Any, nd: int = 2) -> str:
    """A table cell: ``-`` for None, ``inf`` for non-finite, integers as they are, else `nd`
    decimals (3 significant digits from 1e4 up)."""
    if x is None:
        return "-"
    if isinstance(x, float) and not np.isfinite(x):
        return "inf"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{x:.{nd}f}" if abs(x) < 1e4 else f"{x:.3g}"


def _cell(r: Mapping[str, Any] | None, key: str, nd: int = 2) -> str:
    return fmt(r[key], nd) if r else "-"


def _footstep_row(miss: str, name: str, s: MotionSummary) -> str:
    return (f"| {miss} | {name} | {fmt(s['f_est'])} | {fmt(s['v_tol_95'], 0)} | {fmt(s['step_mean_s'], 3)} | "
            f"{fmt(s['step_std_s'], 3)} | {fmt(s['robust_f_est'])} | {fmt(s['robust_v_tol_95'], 0)} | "
            f"{fmt(s['robust_step_mean_s'], 3)} | {fmt(s['robust_step_std_s'], 3)} | {fmt(s['skate_cm_s'], 1)} |")


def _fs_cell(s: MotionSummary) -> str:
    return f"{fmt(s['f_est'])} / {fmt(s['v_tol_95'], 0)} / {fmt(s['robust_v_tol_95'], 0)}"


def _models_table(run: ReportRun, models: Sequence[ModelRow]) -> list[str]:
    lines = [
        f"# graphmoglow reproduce — preset `{run.preset}`",
        "",
        f"Data: `{run.data_dir}`; {run.n_sequences} test sequences of {run.frames} frames after a 10-frame seed; "
        f"seeds: {json.dumps(run.seed_report)}. Wall time {run.wall_s / 60:.1f} min (cached parts excluded).",
        "",
        "## Models",
        "",
        "| model | steps | params | best val NLL (nats/dim) | test NLL (nats/dim) | test bits/frame |",
        "|---|---|---|---|---|---|",
    ]
    for m in models:
        t = m.test_nll
        lines.append(f"| {m.name.upper()} | {m.steps} | {m.parameters / 1e6:.2f}M | {fmt(m.best_val_nll, 3)} | "
                     f"{fmt(t.get('nats_per_dim'), 3)} | {fmt(t.get('bits_per_frame'), 1)} |")
    return lines


def _footstep_table(grid: GridResults) -> list[str]:
    lines = [
        "",
        "## Table I analogue: footstep analysis of generated motion",
        "",
        "MoGlow's definition (a footstep = a maximal run of heel horizontal speed below v_tol) and the",
        "jitter-robust one (runs split by one frame are merged, runs under 2 frames dropped).",
        "f_est: footsteps per 100-frame sequence at the curve's maximum; v95: first v_tol (cm/s)",
        "reaching 95 % of it; mu, sigma: step duration (s) at v95.",
        "",
        "| Miss | Model | f_est | v95 | mu | sigma | robust f_est | robust v95 | robust mu | robust sigma | skate (cm/s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        _footstep_row("-", "GT", grid.ground_truth),
    ]
    for label, spec in grid.settings.items():
        for m in grid.models:
            lines.append(_footstep_row(label, m.upper(), grid.rows[m, spec].generation))
    if grid.ground_truth_by_content:
        shown = [m for m in grid.models if m in grid.by_content]
        head = " | ".join(f"{m.upper()} f_est / v95 / robust v95" for m in shown)
        lines += ["", "By content, complete history (MoGlow f_est / v95, then the robust v95):", "",
                  f"| content | n | GT f_est / v95 / robust v95 | {head} |", "|---|---|---|" + "---|" * len(shown)]
        for c, s in grid.ground_truth_by_content.items():
            cells = [_fs_cell(s)] + [_fs_cell(grid.by_content[m][c]) for m in shown]
            lines.append(f"| {c} | {s['n']} | " + " | ".join(cells) + " |")
    return lines


def _bones_table(grid: GridResults, candidates: int) -> list[str]:
    lines = [
        "",
        "## Table II analogue: bone lengths (cm) and hidden-marker error (cm)",
        "",
        "Generation: the 100 generated frames. Reconstruction: the 10 history frames after filling the",
        "hidden markers; `paper` = forward generation, then the time-reversed sequence generates the",
        f"past; `fill` = this package's procedure with {candidates} candidates per frame, either the one that",
        "agrees best with the observed markers (`best`) or their mean (`mean`). Hidden-marker error = mean per-joint position error of the hidden",
        "joints against the ground truth (root-local frame). RMSE is against the ground-truth skeleton's",
        "bone lengths; sigma = standard deviation over time. `map` = the take's likelihood maximised",
        "over the hidden markers from the fill of `reconstruction.chosen.MAP_START` (the style mixture of joint Gaussians; '-' where the",
        "model kind's chosen setting is the start itself).",
        "",
        "| Miss | Model | gen RMSE | gen sigma | rec RMSE (paper) | rec sigma (paper) | hidden err (paper) | "
        "hidden err (fill, best) | rec RMSE (fill, best) | hidden err (fill, mean) | rec RMSE (fill, mean) | "
        "hidden err (map) | rec RMSE (map) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    gt = grid.ground_truth
    lines.append(f"| - | GT | {fmt(gt['bone_rmse_cm'], 3)} | {fmt(gt['bone_std_cm'], 3)} | - | - | - | - | - | - | - | - | - |")
    for label, spec in grid.settings.items():
        for m in grid.models:
            row = grid.rows[m, spec]
            g = row.generation
            rp, rb, rm, rx = (row.reconstructions.get(k) for k in ("paper", "fill_best", "fill_mean", "map"))
            lines.append(
                f"| {label} | {m.upper()} | {fmt(g['bone_rmse_cm'], 3)} | {fmt(g['bone_std_cm'], 3)} | "
                f"{_cell(rp, 'bone_rmse_cm', 3)} | {_cell(rp, 'bone_std_cm', 3)} | {_cell(rp, 'hidden_marker_error_cm')} | "
                f"{_cell(rb, 'hidden_marker_error_cm')} | {_cell(rb, 'bone_rmse_cm', 3)} | "
                f"{_cell(rm, 'hidden_marker_error_cm')} | {_cell(rm, 'bone_rmse_cm', 3)} | "
                f"{_cell(rx, 'hidden_marker_error_cm')} | {_cell(rx, 'bone_rmse_cm', 3)} |"
            )
    lines += ["", "Baselines on the same hidden history markers (fitted on the training windows):", "",
              "| Miss | baseline | hidden err | rec RMSE | rec sigma |", "|---|---|---|---|---|"]
    for label, spec in grid.settings.items():
        for b, r in grid.baselines.get(spec, {}).items():
            lines.append(f"| {label} | {b} | {fmt(r['hidden_marker_error_cm'])} | {fmt(r['bone_rmse_cm'], 3)} | "
                         f"{fmt(r['bone_std_cm'], 3)} |")
    return lines


def _integrity_table(grid: GridResults) -> list[str]:
    lines = ["", "## Beyond the paper: diversity, timing, integrity", "",
             "Diversity: mean pairwise distance (cm per joint per frame) between generated sequences that",
             "share a seed window. Seconds: wall time of generating (or reconstructing) all sequences.",
             "Changed outside mask: entries of a reconstruction that differ from the input where nothing",
             "was hidden (must be 0).", "",
             "| Miss | Model | diversity (cm) | all finite | gen s | rec s (paper) | rec s (fill, best) | changed outside mask |",
             "|---|---|---|---|---|---|---|---|"]
    for label, spec in grid.settings.items():
        for m in grid.models:
            row = grid.rows[m, spec]
            g, rp, rb = row.generation, row.reconstructions.get("paper"), row.reconstructions.get("fill_best")
            changed = sum(r["changed_outside_mask"] for r in row.reconstructions.values())
            lines.append(f"| {label} | {m.upper()} | {fmt(g.get('diversity_cm'))} | {g.get('finite')} | "
                         f"{fmt(g.get('seconds'), 1)} | {_cell(rp, 'seconds', 1)} | "
                         f"{_cell(rb, 'seconds', 1)} | {changed if rp else '-'} |")
    return lines


def report_markdown(run: ReportRun, models: Sequence[ModelRow], grid: GridResults,
                    figures: Mapping[str, str]) -> str:
    """report.md: models, Table I (footsteps), Table II (bones, hidden-marker error, baselines),
    diversity / timing / integrity, and the figures ({caption: relative path})."""
    lines = _models_table(run, models) + _footstep_table(grid) + _bones_table(grid, run.candidates)
    lines += _integrity_table(grid) + ["", "## Figures", ""]
    lines += [f"![{key}]({rel})" for key, rel in figures.items()]
    lines.append("")
    return "\n".join(lines)
