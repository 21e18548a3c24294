"""Every plot of the experiment: footstep curves (the paper's Figs. 6 and 7), training curves,
and the strips of generated / reconstructed motion (Figs. 4 and 5) under REPORT_DIR/figures.

Sits at the end of the pipeline: it reads results (`graphmoglow.tables` summaries,
`graphmoglow.evaluate` dicts), the runs' ``log.csv`` and the cached sequence files, and draws
them; it computes no metric.  `plot_footstep_curves` is the one footstep plotter: the report,
the demo and ``graphmoglow evaluate --plot`` all call it.  Matplotlib is imported only when a
figure is drawn (Agg backend); every image is written atomically.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from .atomic import save_with
from .errors import GraphMoGlowError
from .metrics.footsteps import FootstepResult

if TYPE_CHECKING:
    from .skeleton import Skeleton
    from .tables import GridResults

#: Footstep definition -> the name a panel title uses.
DEFINITIONS: dict[str, str] = {"moglow": "MoGlow", "robust": "robust"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _curve_of(result: Any, definition: str) -> tuple[np.ndarray, np.ndarray, float | None]:
    """(v_tol cm/s, footsteps per sequence, v_tol_95 or None) of one result.

    `result` is a `FootstepResult`, a ``footsteps`` dict, an `evaluate_sequences` dict, or a
    `tables.MotionSummary` (keys ``curve_v``, ``curve_count`` / ``robust_curve_count``).
    """
    if definition not in DEFINITIONS:
        raise GraphMoGlowError(f"unknown footstep definition {definition!r}; use {' or '.join(DEFINITIONS)}")
    if isinstance(result, FootstepResult):
        return result.v_tol, result.count, result.v_tol_95
    if isinstance(result, Mapping):
        if "curve_v" in result:
            prefix = "robust_" if definition == "robust" else ""
            return (np.asarray(result["curve_v"], float), np.asarray(result[f"{prefix}curve_count"], float),
                    result.get(f"{prefix}v_tol_95"))
        if "footsteps" in result:
            result = result["footsteps"]
        if definition == "robust" and "robust" in result:
            result = result["robust"]
        if "curve" in result:
            c = result["curve"]
            return np.asarray(c["v_tol"], float), np.asarray(c["count"], float), result.get("v_tol_95")
    raise GraphMoGlowError("cannot find a footstep curve in the result given to the plot")


def plot_footstep_curves(results: Mapping[str, Any], path: str | Path,
                         definition: str | Sequence[str] = "moglow", title: str | None = None,
                         reference: str | None = None) -> None:
    """Footstep count against tolerance v_tol for every labelled result, black dots at v_tol^95.

    Arguments:
        results: {label: result} in legend order; a result is anything `_curve_of` reads
            (FootstepResult, ``footsteps`` dict, `evaluate_sequences` dict, table summary).
        path: PNG (or any matplotlib format), written atomically.
        definition: ``"moglow"`` or ``"robust"``, or a sequence of them: one panel each.
        title: appended to each panel's title ("MoGlow definition, <title>").
        reference: the label drawn dashed (the ground truth), if any.

    The tolerance axis is linear below 10 cm/s and logarithmic above, where the curves of
    walking and running separate.
    """
    definitions = [definition] if isinstance(definition, str) else list(definition)
    if not results:
        raise GraphMoGlowError("no footstep curves to plot")
    if not definitions:
        raise GraphMoGlowError("no footstep definition to plot")
    curves = [[(label, *_curve_of(res, d)) for label, res in results.items()] for d in definitions]
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(definitions), figsize=(5 * len(definitions), 3.4), dpi=90, squeeze=False)
    try:
        for ax, d, panel in zip(axes[0], definitions, curves):
            for label, v, count, v95 in panel:
                ax.plot(v, count, label=label, lw=1.5, ls="--" if label == reference else "-")
                if v95 is not None:
                    ax.plot([v95], [np.interp(v95, v, count)], "k.", ms=8)
            ax.set_xscale("symlog", linthresh=10)
            ax.set_xlabel("v_tol (cm/s)")
            ax.set_ylabel("footsteps per sequence")
            ax.set_title(f"{DEFINITIONS[d]} definition" + (f", {title}" if title else ""), fontsize=10)
            ax.legend(fontsize=8)
        fig.tight_layout()
        save_with(path, fig.savefig)
    finally:
        plt.close(fig)


def plot_training_curves(out: Path, models: Sequence[str], path: Path) -> bool:
    """Train and validation NLL (nats/dim) against step and wall time, from each
    ``out/runs/<model>/log.csv``; False (and nothing written) when no run has a log."""
    logs = {}
    for m in models:
        log = out / "runs" / m / "log.csv"
        if log.exists():
            with open(log) as f:
                logs[m] = list(csv.DictReader(f))
    if not logs:
        return False
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), dpi=90)
    try:
        for m, rows in logs.items():
            step = [int(r["step"]) for r in rows]
            wall = [float(r["wall_s"]) / 60 for r in rows]
            train = [float(r["train_nll"]) for r in rows]
            val = [(int(r["step"]), float(r["wall_s"]) / 60, float(r["val_nll"])) for r in rows if r["val_nll"]]
            line, = axes[0].plot(step, train, lw=1, alpha=0.6, label=f"{m.upper()} train")
            axes[0].plot([v[0] for v in val], [v[2] for v in val], "o-", color=line.get_color(),
                         label=f"{m.upper()} val")
            axes[1].plot(wall, train, lw=1, alpha=0.6, color=line.get_color())
            axes[1].plot([v[1] for v in val], [v[2] for v in val], "o-", color=line.get_color(), label=m.upper())
        axes[0].set_xlabel("step")
        axes[1].set_xlabel("wall time (min)")
        for ax in axes:
            ax.set_ylabel("NLL (nats / pose dim, cm space)")
            ax.legend(fontsize=7)
        fig.tight_layout()
        save_with(path, fig.savefig)
    finally:
        plt.close(fig)
    return True


def report_figures(out: Path, grid: GridResults, cache: Path, skeleton: Skeleton, history: int) -> dict[str, str]:
    """Draw the report's figures under ``out/figures``; returns {caption: path relative to out}.

    Per missing-marker setting, the footstep curves (both definitions) of the ground truth and
    every model's generation; the training curves; strips of the best model's (STMG when
    present, else the last) generated sequences and of its right-arm reconstruction, read
    from the cached sequence files in `cache`.
    """
    from .io.sequence import load_sequence
    from .viz import render_strip

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    figures: dict[str, str] = {}
    for label, spec in grid.settings.items():
        curves = {"GT": grid.ground_truth} | {m.upper(): grid.rows[m, spec].generation for m in grid.models}
        name = f"footsteps_{spec.replace('+', '_')}.png"
        plot_footstep_curves(curves, fig_dir / name, ("moglow", "robust"), title=f"missing: {label}",
                             reference="GT")
        figures[f"footsteps {label}"] = f"figures/{name}"
    if plot_training_curves(out, grid.models, fig_dir / "training_curves.png"):
        figures["training curves"] = "figures/training_curves.png"
    best = "stmg" if "stmg" in grid.models else list(grid.models)[-1]
    gen = load_sequence(cache / f"{best}_none_gen.npz")
    for i in range(min(3, len(gen.clips))):
        name = f"strip_{best}_generated_{i}.png"
        render_strip(gen.clips[i], skeleton, fig_dir / name, mask=gen.hidden[i], generated=gen.generated[i],
                     title=f"{best.upper()} generated, seed {int(gen.seed_index[i])}")
        figures[f"strip_gen_{i}"] = f"figures/{name}"
    rec_path = cache / f"{best}_right_arm_rec.npz"
    if rec_path.exists():
        with np.load(rec_path) as rec:
            clips, mask = rec["clips"][0], rec["mask"][0]
        name = f"strip_{best}_reconstructed_right_arm.png"
        render_strip(clips, skeleton, fig_dir / name, mask=mask,
                     title=f"{best.upper()}: right arm hidden in frames 0-{history - 1}, reconstructed (red)")
        figures["strip_rec"] = f"figures/{name}"
    return figures
