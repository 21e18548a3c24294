"""The paper's experiment (Sec. IV-C, Tables I and II) as one resumable command, and the demo.

`reproduce`: for MG, SMG and STMG (trained here, or reused from REPORT_DIR/runs):

1. test sequences: 10-frame seeds + 100 real frames cut from the test split's clips
   (`sampling.cut_seeds`: the first window of every clip that has H + 100 frames, then the
   second windows, ...; if there are fewer than 150 such windows they are reused, each
   reuse drawing new latents — the report states how many);
2. for each missing-marker setting (none, right arm, left leg, both, random 4), hide the
   markers in the seed history, generate 100 frames under the data's control, and
   reconstruct the hidden markers of the history (the paper's forward-then-reversed
   procedure, and this package's ``fill`` procedure with best-of-N candidates);
3. evaluate: footsteps (Table I), bone lengths (Table II), hidden-marker error, foot
   skating, diversity, test NLL; the ground truth and the gap-filling baselines go through
   the same metrics;
4. write REPORT_DIR/report.md, footstep curves (Figs. 6, 7) and strips (Figs. 4, 5).

Every (model, setting) result is cached as JSON in REPORT_DIR/cache, so an interrupted run
resumes where it stopped; everything is seeded, so a rerun gives the same numbers.

`demo`: a few minutes on 2 cores: prepare a subset of the Bandai clips, train a small STMG,
generate with the right arm hidden, reconstruct, evaluate, render a GIF and strips.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .atomic import save_json, save_npz, save_with
from .errors import GraphMoGlowError

#: Table label -> --mask setting (paper Sec. IV-A).
SETTINGS: dict[str, str] = {
    "-": "none",
    "RA": "right_arm",
    "LL": "left_leg",
    "RA & LL": "right_arm+left_leg",
    "R4M": "random4",
}
MODEL_NAMES = ("mg", "smg", "stmg")
BASELINE_NAMES = ("linear", "cubic", "pca", "gaussian")


# --- pieces ----------------------------------------------------------------------------------


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def train_or_reuse(model: str, preset: str, data_dir: Path, run: Path, steps: int | None,
                   bf16: bool, seed: int, sets: Sequence[str] = ()) -> Path:
    """Path of the run's best checkpoint, training or resuming it when it is not finished."""
    from .checkpoint import read_checkpoint as _read_checkpoint
    from .config import resolve_config
    from .train import train

    mc, tc = resolve_config(model, preset, sets=list(sets), steps=steps, seed=seed)
    last, best = run / "last.pt", run / "best.pt"
    if last.exists():
        ckpt = _read_checkpoint(last)
        if ckpt["model_config"] != mc.to_dict():
            raise GraphMoGlowError(
                f"{last}: was trained with another model config; use another REPORT_DIR or remove the run"
            )
        if ckpt["step"] >= tc.steps and best.exists():
            _log(f"{model}: reusing {best} (step {ckpt['step']})")
            return best
        _log(f"{model}: resuming at step {ckpt['step']} of {tc.steps}")
        train(mc, tc, data_dir, run, resume=True, bf16=bf16, progress=False)
    else:
        _log(f"{model}: training {tc.steps} steps ({preset} preset)")
        train(mc, tc, data_dir, run, resume=False, bf16=bf16, progress=False)
    return best


def test_sequences(data_dir: Path, history: int, frames: int, n: int):
    """(SeedSet of n windows of H + frames real frames from the test split, data)."""
    from .data import load_prepared
    from .sampling import cut_seeds

    data = load_prepared(data_dir)
    seeds = cut_seeds(data.clips("test"), history + frames, n, data.clip_origins("test"),
                      data.clip_names("test"), source=str(data_dir / "test.npz"))
    return seeds, data


def _summary(metrics: dict) -> dict:
    """The numbers a table row needs, from an `evaluate_sequences` result."""
    fs, bones = metrics["footsteps"], metrics["bones"]
    out = {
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


def _cached(path: Path, fn) -> Any:
    if path.exists():
        return json.loads(path.read_text())
    value = fn()
    save_json(path, value)
    return value


# --- reproduce -------------------------------------------------------------------------------


def reproduce(data_dir: str | Path, preset: str, out: str | Path, steps: int | None = None,
              n_sequences: int = 150, frames: int = 100, seed: int = 0, bf16: bool = False,
              candidates: int = 8, models: Sequence[str] = MODEL_NAMES, sets: Sequence[str] = ()) -> Path:
    """Run (or resume) the whole grid; returns the path of report.md."""
    import torch

    from .baselines import make_filler
    from .data import load_prepared
    from .evaluate import evaluate_sequences
    from .masks import parse_mask
    from .metrics.errors import dataset_nll
    from .reconstruct import reconstruct
    from .sampling import generate
    from .checkpoint import load_checkpoint

    t0 = time.time()
    data_dir, out = Path(data_dir), Path(out)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)

    ckpts = {m: train_or_reuse(m, preset, data_dir, out / "runs" / m, steps, bf16, seed, sets) for m in models}
    loaded = {m: load_checkpoint(p) for m, p in ckpts.items()}
    history = {m.history for m, _ in loaded.values()}
    if len(history) != 1:
        raise GraphMoGlowError(f"the models disagree on the history length: {sorted(history)}")
    h = history.pop()
    seeds, data = test_sequences(data_dir, h, frames, n_sequences)
    skel, fps = data.skeleton, data.fps
    truth = seeds.windows  # (N, H + frames, D)
    n, t_len, d = truth.shape
    m_joints = skel.n_joints
    _log(f"{n} test sequences of {t_len} frames ({json.dumps(seeds.report)})")

    future = truth[:, h:]
    # Rows cut from the same (clip, start) share a history: diversity is measured over them.
    window_id = seeds.clip * 100_000 + seeds.start
    gt = _cached(cache / "ground_truth.json", lambda: _summary(
        evaluate_sequences(future, future, skel, fps)))
    # Per-content breakdown of the ground truth (walk / turns / run), from Bandai's clip names
    # ``dataset-2_{content}_{style}_{id}``; other data sets simply get no breakdown.
    contents = {}
    kinds = [nm.split("_")[1] if nm.count("_") >= 3 else "" for nm in seeds.names]
    for kind in sorted(set(kinds) - {""}):
        sub = future[[i for i, k in enumerate(kinds) if k == kind]]
        contents[kind] = _cached(cache / f"ground_truth_{kind}.json",
                                 lambda sub=sub: _summary(evaluate_sequences(sub, sub, skel, fps)) | {"n": len(sub)})

    train_windows = data.windows("train")
    val_windows = data.windows("val")
    results: dict[str, dict] = {}
    nll: dict[str, dict] = {}
    for model_name, (model, info) in loaded.items():
        nll[model_name] = _cached(cache / f"{model_name}_nll.json",
                                  lambda model=model: dataset_nll(model, data.windows("test")))
        for label, spec in SETTINGS.items():
            key = f"{model_name}_{spec}"
            setting = parse_mask(spec, skel)
            # Hidden markers: in the seed history only (paper protocol); random4 draws per sequence.
            mask_h = setting.build(n, h, m_joints, seed=seed)
            full_mask = np.zeros((n, t_len, m_joints), dtype=bool)
            full_mask[:, :h] = mask_h

            def run_generation(model=model, mask_h=mask_h, key=key):
                _log(f"generate {key}")
                t_start = time.perf_counter()
                g = generate(model, truth[:, :h], truth[:, h:, -3:], frames, 1, 1.0,
                             mask_h if mask_h.any() else None, seed)
                seconds = time.perf_counter() - t_start
                _save_sequences(cache / f"{key}_gen.npz", g, truth, seeds.origin, ckpts[model_name], skel, fps, spec)
                finite = bool(np.isfinite(g["clips"]).all())
                return _summary(evaluate_sequences(future, g["clips"], skel, fps, generated=g["generated"],
                                                   seed_index=window_id)) | {"seconds": seconds, "finite": finite}

            entry = {"generation": _cached(cache / f"{key}_gen.json", run_generation)}
            if mask_h.any():
                for procedure, samples, combine in (("paper", 1, "best"), ("fill", candidates, "best"),
                                                    ("fill", candidates, "mean")):
                    tag = procedure if procedure == "paper" else f"{procedure}_{combine}"

                    def run_recon(model=model, full_mask=full_mask, procedure=procedure, samples=samples,
                                  combine=combine, key=key, tag=tag):
                        _log(f"reconstruct {key} ({tag}, {samples} candidate(s))")
                        t_start = time.perf_counter()
                        rec = reconstruct(model, truth, full_mask, procedure=procedure, samples=samples,
                                          combine=combine, seed=seed)
                        seconds = time.perf_counter() - t_start
                        if procedure == "paper":
                            save_npz(cache / f"{key}_rec.npz", clips=rec, mask=full_mask, ground_truth=truth)
                        changed = _changed_outside_mask(rec, truth, full_mask)
                        return _recon_summary(rec, truth, full_mask, h, skel, fps) | {
                            "seconds": seconds, "changed_outside_mask": changed}

                    entry[f"reconstruction_{tag}"] = _cached(cache / f"{key}_rec_{tag}.json", run_recon)
            results[key] = entry

    # Per content (walk / turns / run) with a complete history: the pooled numbers mix gaits
    # whose footstep curves differ (running has a second peak near 150-200 cm/s).
    by_content: dict[str, dict[str, dict]] = {}
    for model_name in loaded:
        seqs = None
        for kind in contents:
            def run_content(kind=kind, model_name=model_name):
                nonlocal seqs
                from .sampling import load_sequence

                if seqs is None:
                    seqs = load_sequence(cache / f"{model_name}_none_gen.npz")
                rows = [i for i, k in enumerate(kinds) if k == kind]
                return _summary(evaluate_sequences(future[rows], seqs.clips[rows], skel, fps,
                                                   generated=seqs.generated[rows])) | {"n": len(rows)}

            by_content.setdefault(model_name, {})[kind] = _cached(
                cache / f"{model_name}_none_content_{kind}.json", run_content)

    baselines: dict[str, dict] = {}
    for label, spec in SETTINGS.items():
        if spec == "none":
            continue
        mask_h = parse_mask(spec, skel).build(n, h, m_joints, seed=seed)
        full_mask = np.zeros((n, t_len, m_joints), dtype=bool)
        full_mask[:, :h] = mask_h
        for b in BASELINE_NAMES:
            def run_baseline(b=b, full_mask=full_mask, spec=spec):
                _log(f"baseline {b} {spec}")
                filler = make_filler(b)
                if b in ("pca", "gaussian"):
                    vmask = parse_mask(spec, skel).build(len(val_windows), val_windows.shape[1], m_joints, seed=seed + 1)
                    filler.fit(train_windows, val_windows, vmask)
                else:
                    filler.fit(train_windows)
                rec = filler.fill(truth.copy(), full_mask)
                return _recon_summary(rec, truth, full_mask, h, skel, fps)

            baselines[f"{b}_{spec}"] = _cached(cache / f"baseline_{b}_{spec}.json", run_baseline)

    figures = _figures(out, loaded.keys(), gt, results, cache, skel, fps, h)
    wall = time.time() - t0
    text = _report_text(preset, data_dir, seeds.report, gt, contents, results, baselines, nll, loaded,
                        figures, wall, n, frames, candidates, by_content)
    path = out / "report.md"
    save_with(path, lambda tmp: tmp.write_text(text))
    _log(f"wrote {path} ({wall:.0f} s)")
    return path


def _recon_summary(rec: np.ndarray, truth: np.ndarray, mask: np.ndarray, h: int, skel, fps: float) -> dict:
    """Metrics of reconstructed history frames (the frames that had holes) against the truth."""
    from .evaluate import evaluate_sequences

    hist_rec, hist_truth, hist_mask = rec[:, :h], truth[:, :h], mask[:, :h]
    r = evaluate_sequences(hist_truth, hist_rec, skel, fps, mask=hist_mask, ground_truth=hist_truth,
                           task="reconstruction")
    return {
        "hidden_marker_error_cm": r["hidden_marker_error_cm"],
        "bone_rmse_cm": r["bones"]["rmse_cm"],
        "bone_std_cm": r["bones"]["std_cm"],
        "per_joint_cm": r["hidden_marker_error_per_joint_cm"],
    }


def _changed_outside_mask(rec: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> int:
    """Entries (pose values and controls) that differ from the input where nothing was hidden."""
    m = mask.shape[-1]
    pose_changed = (rec[..., : 3 * m] != truth[..., : 3 * m]).reshape(*mask.shape, 3) & ~mask[..., None]
    return int(pose_changed.sum() + (rec[..., 3 * m :] != truth[..., 3 * m :]).sum())


def _save_sequences(path: Path, g: dict, truth: np.ndarray, origin: np.ndarray, ckpt: Path, skel, fps: float,
                    spec: str) -> None:
    from .sampling import save_sequence

    header = {"checkpoint": str(ckpt), "mask": spec, "skeleton": skel.to_dict(), "fps": fps,
              "control": "data", "source": "reproduce"}
    save_sequence(path, g["clips"], g["mask"], g["generated"], g["seed_index"], header, origin=origin,
                  ground_truth=truth)


def _figures(out: Path, models, gt: dict, results: dict, cache: Path, skel, fps: float, h: int) -> dict:
    """Footstep curves (Figs. 6, 7) and strips (Figs. 4, 5) under REPORT_DIR/figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .sampling import load_sequence
    from .viz import render_strip

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    figures: dict[str, str] = {}
    for label, spec in SETTINGS.items():
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), dpi=90)
        curves = [("GT", gt)] + [(m.upper(), results[f"{m}_{spec}"]["generation"]) for m in models]
        for ax, (definition, prefix) in zip(axes, (("MoGlow", ""), ("robust", "robust_"))):
            for name, s in curves:
                v, c = np.asarray(s["curve_v"]), np.asarray(s[f"{prefix}curve_count"])
                ax.plot(v, c, label=name, lw=1.5, ls="--" if name == "GT" else "-")
                v95 = s[f"{prefix}v_tol_95"]
                if v95 is not None:
                    ax.plot([v95], [np.interp(v95, v, c)], "k.", ms=8)
            ax.set_xscale("symlog", linthresh=10)
            ax.set_xlabel("v_tol (cm/s)")
            ax.set_ylabel("footsteps per sequence")
            ax.set_title(f"{definition} definition, missing: {label}", fontsize=10)
            ax.legend(fontsize=8)
        fig.tight_layout()
        name = f"footsteps_{spec.replace('+', '_')}.png"
        save_with(fig_dir / name, fig.savefig)
        plt.close(fig)
        figures[f"footsteps {label}"] = f"figures/{name}"
    curves = _training_curves(out, models, fig_dir / "training_curves.png")
    if curves:
        figures["training curves"] = "figures/training_curves.png"
    best = "stmg" if "stmg" in models else list(models)[-1]
    gen = load_sequence(cache / f"{best}_none_gen.npz")
    for i in range(min(3, len(gen.clips))):
        name = f"strip_{best}_generated_{i}.png"
        render_strip(gen.clips[i], skel, fig_dir / name, mask=gen.mask[i], generated=gen.generated[i],
                     title=f"{best.upper()} generated, seed {int(gen.seed_index[i])}")
        figures[f"strip_gen_{i}"] = f"figures/{name}"
    rec_path = cache / f"{best}_right_arm_rec.npz"
    if rec_path.exists():
        rec = np.load(rec_path)
        name = f"strip_{best}_reconstructed_right_arm.png"
        render_strip(rec["clips"][0], skel, fig_dir / name, mask=rec["mask"][0],
                     title=f"{best.upper()}: right arm hidden in frames 0-{h - 1}, reconstructed (red)")
        figures["strip_rec"] = f"figures/{name}"
    return figures


def _training_curves(out: Path, models, path: Path) -> bool:
    """Train and validation NLL (nats/dim) against step and wall time, from each run's log.csv."""
    import csv

    import matplotlib.pyplot as plt

    logs = {}
    for m in models:
        log = out / "runs" / m / "log.csv"
        if log.exists():
            with open(log) as f:
                logs[m] = list(csv.DictReader(f))
    if not logs:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), dpi=90)
    for m, rows in logs.items():
        step = [int(r["step"]) for r in rows]
        wall = [float(r["wall_s"]) / 60 for r in rows]
        train = [float(r["train_nll"]) for r in rows]
        val = [(int(r["step"]), float(r["wall_s"]) / 60, float(r["val_nll"])) for r in rows if r["val_nll"]]
        line, = axes[0].plot(step, train, lw=1, alpha=0.6, label=f"{m.upper()} train")
        axes[0].plot([v[0] for v in val], [v[2] for v in val], "o-", color=line.get_color(), label=f"{m.upper()} val")
        axes[1].plot(wall, train, lw=1, alpha=0.6, color=line.get_color())
        axes[1].plot([v[1] for v in val], [v[2] for v in val], "o-", color=line.get_color(), label=m.upper())
    axes[0].set_xlabel("step")
    axes[1].set_xlabel("wall time (min)")
    for ax in axes:
        ax.set_ylabel("NLL (nats / pose dim, cm space)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_with(path, fig.savefig)
    plt.close(fig)
    return True


def _f(x: Any, nd: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not np.isfinite(x):
        return "inf"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{x:.{nd}f}" if abs(x) < 1e4 else f"{x:.3g}"


def _report_text(preset, data_dir, seed_report, gt, contents, results, baselines, nll, loaded, figures,
                 wall, n, frames, candidates, by_content=None) -> str:
    models = list(loaded)
    lines = [
        f"# graphmoglow reproduce — preset `{preset}`",
        "",
        f"Data: `{data_dir}`; {n} test sequences of {frames} frames after a 10-frame seed; "
        f"seeds: {json.dumps(seed_report)}. Wall time {wall / 60:.1f} min (cached parts excluded).",
        "",
        "## Models",
        "",
        "| model | steps | params | best val NLL (nats/dim) | test NLL (nats/dim) | test bits/frame |",
        "|---|---|---|---|---|---|",
    ]
    for m, (model, info) in loaded.items():
        p = sum(x.numel() for x in model.parameters())
        t = nll[m]
        lines.append(f"| {m.upper()} | {info['step']} | {p / 1e6:.2f}M | {_f(info['best_val_nll'], 3)} | "
                     f"{_f(t.get('nats_per_dim'), 3)} | {_f(t.get('bits_per_frame'), 1)} |")
    lines += [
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
    ]

    def fs_row(miss, name, s):
        return (f"| {miss} | {name} | {_f(s['f_est'])} | {_f(s['v_tol_95'], 0)} | {_f(s['step_mean_s'], 3)} | "
                f"{_f(s['step_std_s'], 3)} | {_f(s['robust_f_est'])} | {_f(s['robust_v_tol_95'], 0)} | "
                f"{_f(s['robust_step_mean_s'], 3)} | {_f(s['robust_step_std_s'], 3)} | {_f(s['skate_cm_s'], 1)} |")

    lines.append(fs_row("-", "GT", gt))
    for label, spec in SETTINGS.items():
        for m in models:
            lines.append(fs_row(label, m.upper(), results[f"{m}_{spec}"]["generation"]))
    if contents:
        by_content = by_content or {}
        head = " | ".join(f"{m.upper()} f_est / v95 / robust v95" for m in models if m in by_content)
        lines += ["", "By content, complete history (MoGlow f_est / v95, then the robust v95):", "",
                  f"| content | n | GT f_est / v95 / robust v95 | {head} |",
                  "|---|---|---|" + "---|" * len([m for m in models if m in by_content])]
        for c, s in contents.items():
            cells = [f"{_f(s['f_est'])} / {_f(s['v_tol_95'], 0)} / {_f(s['robust_v_tol_95'], 0)}"]
            for m in models:
                if m in by_content:
                    r = by_content[m][c]
                    cells.append(f"{_f(r['f_est'])} / {_f(r['v_tol_95'], 0)} / {_f(r['robust_v_tol_95'], 0)}")
            lines.append(f"| {c} | {s['n']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Table II analogue: bone lengths (cm) and hidden-marker error (cm)",
        "",
        "Generation: the 100 generated frames. Reconstruction: the 10 history frames after filling the",
        "hidden markers; `paper` = forward generation, then the time-reversed sequence generates the",
        f"past; `fill` = this package's procedure with {candidates} candidates per frame, either the one that",
        "agrees best with the observed markers (`best`) or their mean (`mean`). Hidden-marker error = mean per-joint position error of the hidden",
        "joints against the ground truth (root-local frame). RMSE is against the ground-truth skeleton's",
        "bone lengths; sigma = standard deviation over time.",
        "",
        "| Miss | Model | gen RMSE | gen sigma | rec RMSE (paper) | rec sigma (paper) | hidden err (paper) | "
        "hidden err (fill, best) | rec RMSE (fill, best) | hidden err (fill, mean) | rec RMSE (fill, mean) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines.append(f"| - | GT | {_f(gt['bone_rmse_cm'], 3)} | {_f(gt['bone_std_cm'], 3)} | - | - | - | - | - | - | - |")
    for label, spec in SETTINGS.items():
        for m in models:
            e = results[f"{m}_{spec}"]
            g = e["generation"]
            rp, rb, rm = (e.get(f"reconstruction_{k}") for k in ("paper", "fill_best", "fill_mean"))

            def col(r, key, nd=2):
                return _f(r[key], nd) if r else "-"

            lines.append(
                f"| {label} | {m.upper()} | {_f(g['bone_rmse_cm'], 3)} | {_f(g['bone_std_cm'], 3)} | "
                f"{col(rp, 'bone_rmse_cm', 3)} | {col(rp, 'bone_std_cm', 3)} | {col(rp, 'hidden_marker_error_cm')} | "
                f"{col(rb, 'hidden_marker_error_cm')} | {col(rb, 'bone_rmse_cm', 3)} | "
                f"{col(rm, 'hidden_marker_error_cm')} | {col(rm, 'bone_rmse_cm', 3)} |"
            )
    lines += ["", "Baselines on the same hidden history markers (fitted on the training windows):", "",
              "| Miss | baseline | hidden err | rec RMSE | rec sigma |", "|---|---|---|---|---|"]
    for label, spec in SETTINGS.items():
        for b in BASELINE_NAMES:
            r = baselines.get(f"{b}_{spec}")
            if r:
                lines.append(f"| {label} | {b} | {_f(r['hidden_marker_error_cm'])} | {_f(r['bone_rmse_cm'], 3)} | "
                             f"{_f(r['bone_std_cm'], 3)} |")
    lines += ["", "## Beyond the paper: diversity, timing, integrity", "",
              "Diversity: mean pairwise distance (cm per joint per frame) between generated sequences that",
              "share a seed window. Seconds: wall time of generating (or reconstructing) all sequences.",
              "Changed outside mask: entries of a reconstruction that differ from the input where nothing",
              "was hidden (must be 0).", "",
              "| Miss | Model | diversity (cm) | all finite | gen s | rec s (paper) | rec s (fill, best) | changed outside mask |",
              "|---|---|---|---|---|---|---|---|"]
    for label, spec in SETTINGS.items():
        for m in models:
            e = results[f"{m}_{spec}"]
            g, rp, rb = e["generation"], e.get("reconstruction_paper"), e.get("reconstruction_fill_best")
            changed = sum(r["changed_outside_mask"] for k, r in e.items() if k.startswith("reconstruction"))
            lines.append(f"| {label} | {m.upper()} | {_f(g.get('diversity_cm'))} | {g.get('finite')} | "
                         f"{_f(g.get('seconds'), 1)} | {_f(rp['seconds'], 1) if rp else '-'} | "
                         f"{_f(rb['seconds'], 1) if rb else '-'} | {changed if rp else '-'} |")
    lines += ["", "## Figures", ""]
    for key, rel in figures.items():
        lines.append(f"![{key}]({rel})")
    lines.append("")
    return "\n".join(lines)


# --- demo ------------------------------------------------------------------------------------

#: The demo's model: an STMG small enough to train 600 steps in about 1.5 minutes on 2 cores.
DEMO_SETS = ("hidden=64", "gcn_features=8", "stgcn_features=8", "train.batch_size=16",
             "train.warmup=50", "train.eval_every=100", "train.ckpt_every=100", "train.val_windows=64")


def demo(source: str | Path, out: str | Path, clips: int = 120, steps: int = 600, seed: int = 0) -> Path:
    """prepare -> train -> generate (right arm hidden) -> reconstruct -> evaluate -> render."""
    from .evaluate import evaluate_sequences, plot_footstep_curves
    from .masks import parse_mask
    from .prepare import PrepareConfig, find_sources, prepare
    from .reconstruct import reconstruct
    from .sampling import generate, save_sequence
    from .checkpoint import load_checkpoint
    from .config import resolve_config
    from .train import train
    from .viz import render_animation, render_strip

    t0 = time.time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = find_sources([str(source)])
    if not files:
        raise GraphMoGlowError(f"{source}: no BVH or npz files found")
    pick = [str(f) for f in files[:: max(1, len(files) // clips)][:clips]]
    prep = out / "prepared"
    _log(f"prepare {len(pick)} of {len(files)} clips -> {prep}")
    prepare(PrepareConfig(sources=pick, out=str(prep), window=40, seed=seed))

    _log(f"train a small STMG for {steps} steps")
    mc, tc = resolve_config("stmg", "cpu", sets=list(DEMO_SETS), steps=steps, seed=seed)
    run = out / "run"
    train(mc, tc, prep, run, resume=(run / "last.pt").exists(), bf16=True, progress=False)
    model, info = load_checkpoint(run / "best.pt")

    seeds, data = test_sequences(prep, model.history, 50, 8)
    skel, fps, h = data.skeleton, data.fps, model.history
    truth = seeds.windows
    mask_h = parse_mask("right_arm", skel).build(len(truth), h, skel.n_joints)
    _log("generate 8 sequences x 50 frames with the right arm hidden in the seed")
    g = generate(model, truth[:, :h], truth[:, h:, -3:], 50, 1, 1.0, mask_h, seed)
    header = {"checkpoint": str(run / "best.pt"), "mask": "right_arm", "skeleton": skel.to_dict(), "fps": fps,
              "control": "data", "source": "demo"}
    save_sequence(out / "generated.npz", g["clips"], g["mask"], g["generated"], g["seed_index"], header,
                  origin=seeds.origin, ground_truth=truth)
    full_mask = np.zeros(truth.shape[:2] + (skel.n_joints,), dtype=bool)
    full_mask[:, :h] = mask_h
    _log("reconstruct the hidden right arm (paper procedure)")
    rec = reconstruct(model, truth, full_mask, procedure="paper", seed=seed)
    save_sequence(out / "reconstructed.npz", rec, full_mask, np.zeros(truth.shape[:2], dtype=bool),
                  np.arange(len(truth)), {**header, "procedure": "paper"}, origin=seeds.origin, ground_truth=truth)

    _log("evaluate")
    gen_metrics = evaluate_sequences(truth[:, h:], g["clips"], skel, fps, generated=g["generated"])
    rec_metrics = _recon_summary(rec, truth, full_mask, h, skel, fps)
    save_json(out / "metrics.json", {"generation": gen_metrics, "reconstruction": rec_metrics})
    plot_footstep_curves({"GT": gen_metrics["reference"]["footsteps"], "STMG": gen_metrics["footsteps"]},
                         out / "footsteps.png")
    _log("render")
    render_animation(g["clips"][0], skel, out / "generated.gif", mask=g["mask"][0], generated=g["generated"][0],
                     origin=seeds.origin[0], fps=fps, title="demo STMG: generated (orange)")
    render_strip(g["clips"][0], skel, out / "generated_strip.png", mask=g["mask"][0], generated=g["generated"][0])
    render_strip(rec[0], skel, out / "reconstructed_strip.png", mask=full_mask[0])
    wall = time.time() - t0
    summary = out / "summary.md"
    text = "\n".join([
        "# graphmoglow demo",
        "",
        f"{len(pick)} Bandai clips, STMG {steps} steps (best val NLL {info['best_val_nll']:.3f} nats/dim), "
        f"8 sequences x 50 frames, right arm hidden in the 10-frame seed. Wall time {wall:.0f} s.",
        "",
        f"- footsteps (MoGlow definition): generated f_est {_f(gen_metrics['footsteps']['f_est'])}, "
        f"v95 {_f(gen_metrics['footsteps']['v_tol_95'], 0)} cm/s; real {_f(gen_metrics['reference']['footsteps']['f_est'])}, "
        f"v95 {_f(gen_metrics['reference']['footsteps']['v_tol_95'], 0)} cm/s",
        f"- bone-length RMSE of generated frames: {_f(gen_metrics['bones']['rmse_cm'], 3)} cm",
        f"- reconstructed right arm: mean error {_f(rec_metrics['hidden_marker_error_cm'])} cm, "
        f"bone RMSE {_f(rec_metrics['bone_rmse_cm'], 3)} cm",
        "",
        "Files: generated.npz, reconstructed.npz, metrics.json, footsteps.png, generated.gif, "
        "generated_strip.png, reconstructed_strip.png, run/ (checkpoints, log.csv), prepared/.",
        "",
    ])
    save_with(summary, lambda tmp: tmp.write_text(text))
    _log(f"done in {wall:.0f} s; see {summary}")
    return summary


# --- command line ----------------------------------------------------------------------------

DEFAULT_BANDAI = "../shared/data/bandai2_locomotion/bvh"


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", default=DEFAULT_BANDAI, help="BVH folder (default: the Bandai clips in ../shared)")
    p.add_argument("--out", default="demo", help="output folder (default: demo/)")
    p.add_argument("--clips", type=int, default=120, help="clips taken from the source (evenly spaced)")
    p.add_argument("--steps", type=int, default=600, help="training steps (default 600: about 1.5 min)")
    p.add_argument("--seed", type=int, default=0)


def demo_command(args: argparse.Namespace) -> int:
    demo(args.source, args.out, args.clips, args.steps, args.seed)
    return 0


def add_reproduce_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="prepared data folder (graphmoglow prepare)")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper", "tiny"])
    p.add_argument("--out", required=True, help="report folder (runs/, cache/, figures/, report.md)")
    p.add_argument("--resume", action="store_true",
                   help="accepted for clarity: a rerun always reuses finished runs and cached results")
    p.add_argument("--steps", type=int, help="training steps per model (overrides the preset)")
    p.add_argument("--sequences", type=int, default=150)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--candidates", type=int, default=8, help="best-of-N candidates of the fill procedure")
    p.add_argument("--models", default=",".join(MODEL_NAMES))
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="model/train overrides")


def reproduce_command(args: argparse.Namespace) -> int:
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    bad = [m for m in models if m not in MODEL_NAMES]
    if bad:
        raise GraphMoGlowError(f"unknown model(s) {', '.join(bad)}; choose from {', '.join(MODEL_NAMES)}")
    reproduce(args.data, args.preset, args.out, args.steps, args.sequences, args.frames, args.seed, args.bf16,
              args.candidates, models, args.set)
    return 0
