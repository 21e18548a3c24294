"""`graphmoglow demo`: the short end-to-end run, the README's main job.

With the shipped model (the default where models/stmg-bandai2.pt exists; under a minute on 2
cores): prepare the source with the default split (the shipped model's test clips stay unseen)
-> generate with the right arm hidden in the seed, reconstruct it and evaluate.  With
``--train`` (or no shipped model; about 100 s): prepare a subset of the clips -> train a small
STMG -> the same.  Generation, reconstruction and evaluation are (one `experiment.run_setting` call: the same
per-setting pipeline as `reproduce`) -> footstep plot, GIF and strips -> summary.md.  Sits on
top of every other job; nothing calls it but the command line.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import save_json, save_with
from .errors import GraphMoGlowError
from .precision import add_precision_arguments
from .tables import RECONSTRUCTION_METRICS, fmt

#: The demo's model: an STMG small enough to train 600 steps in about 1.5 minutes on 2 cores.
DEMO_SETS = ("hidden=64", "gcn_features=8", "stgcn_features=8", "train.batch_size=16",
             "train.warmup=50", "train.eval_every=100", "train.ckpt_every=100", "train.val_windows=64")
DEFAULT_BANDAI = "../shared/data/bandai2_locomotion/bvh"
#: Generated sequences and frames per sequence (after the seed history).
DEMO_SEQUENCES, DEMO_FRAMES = 8, 50


#: The shipped model the demo uses unless told to train its own.
DEMO_CHECKPOINT = "stmg-bandai2"


def demo(source: str | Path, out: str | Path, clips: int = 120, steps: int = 600, seed: int = 0,
         checkpoint: str | None = None, precision: str = "auto") -> Path:
    """prepare -> train (unless `checkpoint`: a path or a shipped name) -> generate (right arm
    hidden) -> reconstruct -> evaluate -> render; returns the path of ``out/summary.md``.
    `precision` (auto / fp32 / bf16, `graphmoglow.precision`) applies to training and to the model runs."""
    import time

    from . import experiment
    from .figures import plot_footstep_curves
    from .prepare import find_sources
    from .io.sequence import save_sequence
    from .precision import resolve_precision

    log = experiment.log_line
    t0 = time.time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = find_sources([str(source)])
    precision = resolve_precision(precision, "cpu")
    log(f"precision {precision}")
    if not files:
        raise GraphMoGlowError(f"{source}: no BVH or npz files found")
    prep = out / "prepared"
    model, info, ckpt_path, what, pick = _demo_model(files, prep, out, clips, steps, seed, checkpoint, precision)

    model.set_bf16(precision == "bf16")
    seeds, data = experiment.test_sequences(prep, model.history, DEMO_FRAMES, None)
    seeds = seeds.spread(DEMO_SEQUENCES)  # over every test clip, not the first ones by name (all runs)
    skel, fps = data.skeleton, data.fps
    truth = seeds.windows
    sequences = experiment.EvaluationSet(truth, seeds.origin, skel, fps, model.history)
    log(f"generate {len(truth)} sequences x {DEMO_FRAMES} frames with the right arm hidden in the seed, "
        "reconstruct it (fill procedure, mean of 8 candidates), evaluate")
    proc = experiment.Procedure("fill", 8, "mean")  # reconstruct's default
    result = experiment.run_setting(model, sequences, "right_arm", procedures=(proc,),
                                    checkpoint=ckpt_path, source="demo", generated_path=out / "generated.npz",
                                    key="demo_right_arm", seed=seed)
    gen_metrics = result.generation_metrics
    rec = result.reconstructed[proc.tag]
    save_sequence(out / "reconstructed.npz", rec, result.full_mask, np.zeros(truth.shape[:2], dtype=bool),
                  np.arange(len(truth)), {**result.header, "procedure": proc.name, "samples": proc.samples, "combine": proc.combine}, origin=seeds.origin,
                  ground_truth=truth)
    filled = result.row.reconstructions[proc.tag]
    rec_metrics = {k: filled[k] for k in RECONSTRUCTION_METRICS}
    save_json(out / "metrics.json", {"generation": gen_metrics, "reconstruction": rec_metrics})
    plot_footstep_curves({"GT": gen_metrics["reference"]["footsteps"], "STMG": gen_metrics["footsteps"]},
                         out / "footsteps.png", reference="GT")
    log("render")
    _demo_render(result.generation, rec, truth, result.full_mask, seeds.origin, skel, fps, out)
    wall = time.time() - t0
    summary = out / "summary.md"
    text = _summary_text(len(pick), what, info, len(truth), model.history, wall, gen_metrics, rec_metrics,
                         bool(checkpoint))
    save_with(summary, lambda tmp: tmp.write_text(text))
    log(f"done in {wall:.0f} s; see {summary}")
    return summary


def _demo_model(files: list[Path], prep: Path, out: Path, clips: int, steps: int, seed: int,
                checkpoint: str | None, precision: str) -> tuple[Any, dict, Path, str, list[str]]:
    """The demo's data and model: with `checkpoint`, every source file prepared with the
    default split and that model loaded; else `clips` evenly spaced files prepared and a small
    STMG trained on them for `steps` steps (resumed where ``out/run`` holds one).  Returns the
    model, its checkpoint info and path, what it is (for the summary) and the files prepared."""
    from . import experiment
    from .checkpoint import load_checkpoint
    from .config import resolve_config
    from .prepare import PrepareConfig, prepare
    from .train import train

    log = experiment.log_line
    if checkpoint is not None:
        pick = [str(f) for f in files]
        log(f"prepare {len(pick)} clips (default split) -> {prep}")
        prepare(PrepareConfig(sources=pick, out=str(prep), window=40))
        model, info = load_checkpoint(checkpoint)
        ckpt_path, what = Path(info["path"]), f"shipped {checkpoint} ({info['step']} steps"
    else:
        pick = [str(f) for f in files[:: max(1, len(files) // clips)][:clips]]
        log(f"prepare {len(pick)} of {len(files)} clips -> {prep}")
        prepare(PrepareConfig(sources=pick, out=str(prep), window=40, seed=seed))
        log(f"train a small STMG for {steps} steps")
        mc, tc = resolve_config("stmg", "cpu", sets=[*DEMO_SETS, f"train.precision={precision}"], steps=steps,
                                seed=seed)
        run = out / "run"
        train(mc, tc, prep, run, resume=(run / "last.pt").exists(), progress=False)
        model, info = load_checkpoint(run / "best.pt")
        ckpt_path, what = run / "best.pt", f"STMG {steps} steps"
    return model, info, ckpt_path, what, pick


def _demo_render(g: dict, rec: np.ndarray, truth: np.ndarray, full_mask: np.ndarray, origin: np.ndarray, skel: Any,
                 fps: float, out: Path) -> None:
    """The first sequence drawn: the generated GIF and strip (`g`: the generation's arrays),
    the reconstruction's strip and its fill against the truth."""
    from .viz import render_animation, render_fill_strip, render_strip

    render_animation(g["clips"][0], skel, out / "generated.gif", mask=g["hidden"][0], generated=g["generated"][0],
                     origin=origin[0], fps=fps, title="demo STMG: generated (orange)")
    render_strip(g["clips"][0], skel, out / "generated_strip.png", mask=g["hidden"][0], generated=g["generated"][0])
    render_strip(rec[0], skel, out / "reconstructed_strip.png", mask=full_mask[0])
    render_fill_strip(truth[0], rec[0], skel, out / "fill_vs_truth.png", full_mask[0])


def _summary_text(n_clips: int, what: str, info: dict, n_sequences: int, history: int, wall: float,
                  gen_metrics: dict, rec_metrics: dict, shipped: bool) -> str:
    """summary.md: what ran, the footsteps and bone lengths of the generated motion, the
    reconstruction's errors, and the files written (`shipped`: no run/ folder)."""
    fs, real = gen_metrics["footsteps"], gen_metrics["reference"]["footsteps"]
    return "\n".join([
        "# graphmoglow demo",
        "",
        f"{n_clips} Bandai clips, {what}, best val NLL {info['best_val_nll']:.3f} nats/dim), "
        f"{n_sequences} sequences x {DEMO_FRAMES} frames, right arm hidden in the {history}-frame seed. "
        f"Wall time {wall:.0f} s.",
        "",
        f"- footsteps (MoGlow definition): generated f_est {fmt(fs['f_est'])}, "
        f"v95 {fmt(fs['v_tol_95'], 0)} cm/s; real {fmt(real['f_est'])}, v95 {fmt(real['v_tol_95'], 0)} cm/s",
        f"- bone-length RMSE of generated frames: {fmt(gen_metrics['bones']['rmse_cm'], 3)} cm",
        f"- reconstructed right arm: mean error {fmt(rec_metrics['hidden_marker_error_cm'])} cm, "
        f"bone RMSE {fmt(rec_metrics['bone_rmse_cm'], 3)} cm (fill_vs_truth.png: the first sequence's fill against "
        "the truth, gap frames marked, each frame's error)",
        "",
        "Files: generated.npz, reconstructed.npz, metrics.json, footsteps.png, generated.gif, "
        "generated_strip.png, reconstructed_strip.png, fill_vs_truth.png, prepared/" + ("." if shipped else ", run/ (checkpoints, log.csv)."),
        "",
    ])


# --- command line ----------------------------------------------------------------------------


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", default=DEFAULT_BANDAI, help="BVH folder (default: the Bandai clips in ../shared)")
    p.add_argument("--out", default="demo", help="output folder (default: demo/)")
    p.add_argument("--clips", type=int, default=120, help="clips taken from the source (evenly spaced)")
    p.add_argument("--steps", type=int, default=600, help="with --train: steps (default 600: about 1.5 min)")
    p.add_argument("--checkpoint", help=f"model to use (a path or a shipped name; default {DEMO_CHECKPOINT} "
                                        "where it is shipped, else a small STMG is trained)")
    p.add_argument("--train", action="store_true", help="train a small STMG instead of using a shipped model")
    p.add_argument("--seed", type=int, default=0)
    add_precision_arguments(p)


def demo_command(args: argparse.Namespace) -> int:
    from .checkpoint import shipped_models

    checkpoint = args.checkpoint
    if checkpoint is None and not args.train and DEMO_CHECKPOINT in shipped_models():
        checkpoint = DEMO_CHECKPOINT
    if checkpoint is not None and args.train:
        raise GraphMoGlowError("--train and --checkpoint exclude each other")
    demo(args.source, args.out, args.clips, args.steps, args.seed, checkpoint, args.precision)
    return 0
