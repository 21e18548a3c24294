"""The paper's experiment (Sec. IV-C, Tables I and II) as one resumable command, `reproduce`;
the per-setting pipeline it shares with the demo, `run_setting`, is `graphmoglow.pipeline`.

For MG, SMG and STMG (trained here, or reused from REPORT_DIR/runs):

1. test sequences: 10-frame seeds + 100 real frames cut from the test split's clips
   (`sampling.cut_seeds`: the first window of every clip that has H + 100 frames, then the
   second windows, ...; if there are fewer than 150 such windows they are reused, each
   reuse drawing new latents — the report states how many);
2. for each missing-marker setting (none, right arm, left leg, both, random 4), `run_setting`
   hides the markers in the seed history, generates 100 frames under the data's control, and
   reconstructs the hidden markers of the history (the paper's forward-then-reversed
   procedure, and this package's ``fill`` procedure with best-of-N candidates);
3. evaluate: footsteps (Table I), bone lengths (Table II), hidden-marker error, foot
   skating, diversity, test NLL; the ground truth and the gap-filling baselines go through
   the same metrics;
4. write REPORT_DIR/report.md (`graphmoglow.tables`), footstep curves (Figs. 6, 7) and strips
   (Figs. 4, 5) (`graphmoglow.figures`).

Every (model, setting) result is cached as JSON in REPORT_DIR/cache, so an interrupted run
resumes where it stopped; everything is seeded, so a rerun gives the same numbers.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .atomic import save_with
from .errors import GraphMoGlowError
from .models import MODELS
from .pipeline import (PAPER, EvaluationSet, Procedure, SettingResult, _cached, changed_outside_mask,  # noqa: F401
                       grid_procedures, log_line, recon_summary, run_setting, test_sequences)
from .precision import add_precision_arguments
from .reconstruction.baselines import BASELINES
from .skeleton import Skeleton
from .tables import GridResults, ModelRow, MotionSummary, ReconstructionSummary, ReportRun, SettingRow, report_markdown, summarize

#: Table label -> --mask setting (paper Sec. IV-A).
SETTINGS: dict[str, str] = {
    "-": "none",
    "RA": "right_arm",
    "LL": "left_leg",
    "RA & LL": "right_arm+left_leg",
    "R4M": "random4",
}
#: The gap-filling baselines of the reconstruction table: every one but the mean pose.
GRID_BASELINES = tuple(b for b in BASELINES if b != "mean")

def train_or_reuse(model: str, preset: str, data_dir: Path, run: Path, steps: int | None,
                   precision: str, seed: int, sets: Sequence[str] = ()) -> Path:
    """Path of the run's best checkpoint, training or resuming it when it is not finished
    (`precision`: auto / fp32 / bf16, `graphmoglow.precision`)."""
    from .checkpoint import read_checkpoint
    from .config import resolve_config
    from .train import train

    mc, tc = resolve_config(model, preset, sets=[*sets, f"train.precision={precision}"], steps=steps, seed=seed)
    last, best = run / "last.pt", run / "best.pt"
    if last.exists():
        ckpt = read_checkpoint(last)
        if ckpt["model_config"] != mc.to_dict():
            raise GraphMoGlowError(
                f"{last}: was trained with another model config; use another REPORT_DIR or remove the run"
            )
        # A time-budgeted run records the length it stopped at as its `steps`.
        if ckpt["step"] >= min(tc.steps, int(ckpt["train_config"].get("steps", tc.steps))) and best.exists():
            log_line(f"{model}: reusing {best} (step {ckpt['step']})")
            return best
        log_line(f"{model}: resuming at step {ckpt['step']} of {tc.steps}")
        train(mc, tc, data_dir, run, resume=True, progress=False)
    else:
        log_line(f"{model}: training {tc.steps} steps ({preset} preset)")
        train(mc, tc, data_dir, run, resume=False, progress=False)
    return best


# --- reproduce -------------------------------------------------------------------------------


def _load_models(data_dir: Path, preset: str, out: Path, steps: int | None, precision: str, seed: int,
                 models: Sequence[str], sets: Sequence[str], given: Mapping[str, str]):
    """(checkpoint paths, {model: (model, info)}, bf16): the given checkpoints, else trained or
    reused runs under out/runs; `precision` resolved once for the CPU."""
    from .checkpoint import load_checkpoint
    from .precision import resolve_precision

    ckpts = {m: (Path(given[m]) if m in given else train_or_reuse(m, preset, data_dir, out / "runs" / m, steps,
                                                                  precision, seed, sets)) for m in models}
    bf16 = resolve_precision(precision, "cpu") == "bf16"
    loaded = {m: load_checkpoint(p) for m, p in ckpts.items()}
    for model, _ in loaded.values():
        model.set_bf16(bf16)
    log_line(f"precision {'bf16' if bf16 else 'fp32'} (asked: {precision})")
    return ckpts, loaded, bf16


def _truth_summaries(cache: Path, future: np.ndarray, kinds: list[str], skel: Skeleton, fps: float):
    """The ground truth's summary and, per content (walk / turns / run, from Bandai's clip names
    ``dataset-2_{content}_{style}_{id}``; other data sets get no breakdown), its breakdown."""
    from .evaluate import evaluate_sequences

    gt = _cached(cache / "ground_truth.json", lambda: summarize(evaluate_sequences(future, future, skel, fps)))
    contents: dict[str, MotionSummary] = {}
    for kind in sorted(set(kinds) - {""}):
        sub = future[[i for i, k in enumerate(kinds) if k == kind]]
        contents[kind] = _cached(cache / f"ground_truth_{kind}.json",
                                 lambda sub=sub: summarize(evaluate_sequences(sub, sub, skel, fps)) | {"n": len(sub)})
    return gt, contents


def _content_rows(cache: Path, model_name: str, future: np.ndarray, kinds: list[str], contents: Mapping,
                  skel: Skeleton, fps: float) -> dict[str, MotionSummary]:
    """Per content with a complete history: the pooled numbers mix gaits whose footstep curves
    differ (running has a second peak near 150-200 cm/s)."""
    from .evaluate import evaluate_sequences
    from .io.sequence import load_sequence

    seqs: list = []
    rows = {}
    for kind in contents:
        def run_content(kind: str = kind) -> MotionSummary:
            if not seqs:
                seqs.append(load_sequence(cache / f"{model_name}_none_gen.npz"))
            idx = [i for i, k in enumerate(kinds) if k == kind]
            return summarize(evaluate_sequences(future[idx], seqs[0].clips[idx], skel, fps,
                                                generated=seqs[0].generated[idx])) | {"n": len(idx)}

        rows[kind] = _cached(cache / f"{model_name}_none_content_{kind}.json", run_content)
    return rows


class _Baselines:
    """The gap-filling baselines of Table II on the test sequences, fitted by
    `reconstruction.starts.fit_baseline` on the training windows: the fillers with a grid choose
    it on validation windows masked as the test ones are (markers hidden in the first H frames:
    the time-aware fillers choose their window on this problem), per setting; the joint
    Gaussian, `map`'s start, takes its validated parameters (choosing per setting costs
    minutes), and its fill and precision are kept, as `map` reads them too."""

    CHOSEN_ON_VALIDATION = ("pca", "gaussian", "st_gaussian", "td_pca")

    def __init__(self, data: Any, truth: np.ndarray, h: int, seed: int, start_metric: str | None) -> None:
        from .reconstruction.chosen import MAP_START
        from .reconstruction.starts import parse_start

        self.train, self.val = data.windows("train"), data.windows("val")
        split = data.split("train")  # each training window's clip name (``style_gaussian`` groups by them)
        self.train_names = [str(split["clip_names"][c]) for c in split["window_clip"]]
        self.truth, self.h, self.seed, self.skel = truth, h, seed, data.skeleton
        self.start_name = parse_start(MAP_START)[0]  # map's start: the baseline its settings were chosen from
        self.start_metric = start_metric
        self.fills: dict[tuple[str, str], np.ndarray] = {}
        self.precisions: dict[str, Any] = {}  # the map start's precision per setting (what its anchor reads)
        self.fitted: dict[str, Any] = {}  # fillers whose parameters do not depend on the setting

    def fill(self, b: str, spec: str, mask: np.ndarray) -> np.ndarray:
        """Baseline `b`'s fill of the test sequences under `spec` (its mask `mask`)."""
        from .masks import protocol_mask
        from .reconstruction.starts import fill_start, fit_baseline

        if (b, spec) in self.fills:
            return self.fills[b, spec]
        if b in self.CHOSEN_ON_VALIDATION:
            vmask = protocol_mask(spec, self.skel, len(self.val), self.val.shape[1], self.h, seed=self.seed + 1)
            filler = fit_baseline(b, self.train, {}, self.val, vmask)
        else:  # the same for every setting: fitted once
            if b not in self.fitted:
                self.fitted[b] = fit_baseline(b, self.train, None if b == "joint_gaussian" else {}, names=self.train_names)
            filler = self.fitted[b]
        if b != self.start_name:
            return filler.fill(self.truth.copy(), mask)
        self.fills[b, spec], self.precisions[spec] = fill_start(filler, self.truth.copy(), mask, self.start_metric)
        return self.fills[b, spec]


def _start_metric(loaded: Mapping) -> str | None:
    """The precision every model's chosen `map` setting reads (they must agree), or None."""
    from .reconstruction.map_config import chosen_map_config

    cfgs = [chosen_map_config(model, info) for model, info in loaded.values()]
    metrics = {c.anchor_metric for c in cfgs if c.uses_precision}
    if len(metrics) > 1:
        raise GraphMoGlowError(f"reproduce: the models' map settings read different precisions ({sorted(metrics)})")
    return metrics.pop() if metrics else None


def _map_rows(cache: Path, loaded: Mapping, rows: dict, masks: Mapping[str, np.ndarray], baselines: _Baselines,
              truth: np.ndarray, bf16: bool, sequences: EvaluationSet) -> None:
    """`map` per model kind (its chosen settings, from `baselines`' start) into `rows`; kinds
    whose setting is 0 steps (the start itself) are left out.  Cached by the settings' hash."""
    from .reconstruction import reconstruct
    from .reconstruction.map_config import chosen_map_config

    for model_name, (model, info) in loaded.items():
        cfg = chosen_map_config(model, info, bf16=bf16)  # the precision resolved once
        if cfg.steps == 0:
            continue
        for spec, full_mask in masks.items():
            def run_map(model: Any = model, full_mask: np.ndarray = full_mask, spec: str = spec,
                        key: str = f"{model_name}_{spec}", cfg: Any = cfg) -> ReconstructionSummary:
                log_line(f"reconstruct {key} (map, {cfg.steps} steps from {baselines.start_name})")
                start = baselines.fill(baselines.start_name, spec, full_mask)
                t_start = time.perf_counter()
                rec = reconstruct(model, truth, full_mask, procedure="map", start=start, map_config=cfg,
                                  start_precision=baselines.precisions.get(spec))
                return recon_summary(rec, truth, full_mask, sequences.skeleton, sequences.fps) | {
                    "seconds": time.perf_counter() - t_start, "changed_outside_mask": changed_outside_mask(rec, truth, full_mask)}

            # keyed by the settings: a cache from other map settings is not reused
            tag = hashlib.sha1(json.dumps(asdict(cfg), sort_keys=True).encode()).hexdigest()[:8]
            rows[model_name, spec].reconstructions["map"] = _cached(
                cache / f"{model_name}_{spec}_rec_map_{tag}.json", run_map)


def reproduce(data_dir: str | Path, preset: str, out: str | Path, steps: int | None = None,
              n_sequences: int = 150, frames: int = 100, seed: int = 0, precision: str = "auto",
              candidates: int = 8, models: Sequence[str] = MODELS, sets: Sequence[str] = (),
              checkpoints: Mapping[str, str] | None = None, map_procedure: bool = True) -> Path:
    """Run (or resume) the whole grid; returns the path of report.md.  `checkpoints` (model ->
    path or shipped name) evaluates those models as they are instead of training them;
    `map_procedure` adds the ``map`` reconstruction (`reconstruction.chosen_map_config` per
    model); `precision` (auto / fp32 / bf16) is resolved once for the CPU and used by every model run."""
    import torch

    from .figures import report_figures
    from .masks import protocol_mask
    from .metrics.errors import dataset_nll

    t0 = time.time()
    data_dir, out = Path(data_dir), Path(out)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    ckpts, loaded, bf16 = _load_models(data_dir, preset, out, steps, precision, seed, models, sets, checkpoints or {})
    history = {m.history for m, _ in loaded.values()}
    if len(history) != 1:
        raise GraphMoGlowError(f"the models disagree on the history length: {sorted(history)}")
    h = history.pop()
    seeds, data = test_sequences(data_dir, h, frames, n_sequences)
    skel, fps = data.skeleton, data.fps
    truth = seeds.windows  # (N, H + frames, D)
    n, t_len, _ = truth.shape
    log_line(f"{n} test sequences of {t_len} frames ({json.dumps(seeds.report)})")
    # Rows cut from the same (clip, start) share a history: diversity is measured over them.
    sequences = EvaluationSet(truth, seeds.origin, skel, fps, h, seed_index=seeds.window_index)
    future = truth[:, h:]
    kinds = [nm.split("_")[1] if nm.count("_") >= 3 else "" for nm in seeds.names]
    gt, contents = _truth_summaries(cache, future, kinds, skel, fps)

    rows: dict[tuple[str, str], SettingRow] = {}
    nll: dict[str, dict] = {}
    for model_name, (model, info) in loaded.items():
        nll[model_name] = _cached(cache / f"{model_name}_nll.json",
                                  lambda model=model: dataset_nll(model, data.windows("test")))
        for spec in SETTINGS.values():
            key = f"{model_name}_{spec}"
            rows[model_name, spec] = run_setting(
                model, sequences, spec, procedures=grid_procedures(candidates), checkpoint=ckpts[model_name],
                source="reproduce", generated_path=cache / f"{key}_gen.npz", key=key, seed=seed, cache=cache).row
    by_content = {m: _content_rows(cache, m, future, kinds, contents, skel, fps) for m in loaded}

    fitted = _Baselines(data, truth, h, seed, _start_metric(loaded))
    masks = {spec: protocol_mask(spec, skel, n, t_len, h, seed=seed) for spec in SETTINGS.values() if spec != "none"}
    baselines: dict[str, dict[str, ReconstructionSummary]] = {}
    for spec, full_mask in masks.items():
        for b in GRID_BASELINES:
            def run_baseline(b: str = b, full_mask: np.ndarray = full_mask, spec: str = spec) -> ReconstructionSummary:
                log_line(f"baseline {b} {spec}")
                return recon_summary(fitted.fill(b, spec, full_mask), truth, full_mask, skel, fps)

            baselines.setdefault(spec, {})[b] = _cached(cache / f"baseline_{b}_{spec}.json", run_baseline)
    if map_procedure:
        _map_rows(cache, loaded, rows, masks, fitted, truth, bf16, sequences)

    grid = GridResults(SETTINGS, list(loaded), gt, contents, by_content, rows, baselines)
    figures = report_figures(out, grid, cache, skel, h)
    wall = time.time() - t0
    model_rows = [ModelRow(m, info["step"], sum(x.numel() for x in model.parameters()), info["best_val_nll"], nll[m])
                  for m, (model, info) in loaded.items()]
    text = report_markdown(ReportRun(preset, data_dir, seeds.report, n, frames, candidates, wall), model_rows, grid,
                           figures)
    path = out / "report.md"
    save_with(path, lambda tmp: tmp.write_text(text))
    log_line(f"wrote {path} ({wall:.0f} s)")
    return path


# --- command line ----------------------------------------------------------------------------


def add_reproduce_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="prepared data folder (graphmoglow prepare)")
    p.add_argument("--preset", default="cpu", choices=["cpu", "long", "paper", "tiny"])
    p.add_argument("--checkpoint", action="append", default=[], metavar="MODEL=CKPT",
                   help="evaluate this checkpoint (a path or a shipped name) for MODEL instead of training it")
    p.add_argument("--out", required=True, help="report folder (runs/, cache/, figures/, report.md)")
    p.add_argument("--resume", action="store_true",
                   help="accepted for clarity: a rerun always reuses finished runs and cached results")
    p.add_argument("--steps", type=int, help="training steps per model (overrides the preset)")
    p.add_argument("--sequences", type=int, default=150)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--candidates", type=int, default=8, help="best-of-N candidates of the fill procedure")
    p.add_argument("--models", default=",".join(MODELS))
    add_precision_arguments(p)
    p.add_argument("--no-map", dest="map_procedure", action="store_false",
                   help="leave out the map reconstruction (the slowest column: Adam through the flow)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="model/train overrides")


def reproduce_command(args: argparse.Namespace) -> int:
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    bad = [m for m in models if m not in MODELS]
    if bad:
        raise GraphMoGlowError(f"unknown model(s) {', '.join(bad)}; choose from {', '.join(MODELS)}")
    given = dict(c.split("=", 1) for c in args.checkpoint if "=" in c)
    if len(given) != len(args.checkpoint) or set(given) - set(models):
        raise GraphMoGlowError("--checkpoint expects MODEL=CKPT for one of the --models")
    reproduce(args.data, args.preset, args.out, args.steps, args.sequences, args.frames, args.seed, args.precision,
              args.candidates, models, args.set, given, args.map_procedure)
    return 0
