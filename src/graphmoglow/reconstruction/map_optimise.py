"""Exact-likelihood gap filling (``reconstruct --procedure map``): the missing entries that
maximise the flow's log-likelihood of the take.

Where it sits: `engine.reconstruct` calls `map_impute` with a trained flow (`models.MotionFlow`), a
take (N, T, D) in cm, its hidden markers (N, T, M) and a start (a cheap fill: the ``fill``
procedure or a baseline).  A normalizing flow gives the exact log-likelihood
sum_t log p(x_t | x_{t-H..t-1}, controls), so the hidden entries X_m are found by gradient
ascent on it through the flow, every observed entry and every control fixed:

    X_m* = argmax  log p_fwd(take) [+ log p_rev(reversed take)] - priors

* forward term: the model's log-likelihood of the frames t >= H;
* reverse term (``directions="both"``, for models trained with time reversal): the same on the
  reversed take (`features.reverse`, with the true step into the cropped window where the take
  has one), which gives the first H frames -- conditioning only in the forward term -- a
  likelihood of their own;
* priors (optional): ``anchor`` * |X - start|^2 (cm^2) keeps the solution near its start --
  or, with ``anchor_metric="gaussian"`` and a spatio-temporal Gaussian start, ``anchor`` * 1/2
  (X - start)^T Lambda (X - start) with Lambda that Gaussian's precision of each frame's hidden
  coordinates (`baselines.FramePrecision`): the start's own log-density, tight where the
  interpolation is sure (short gaps) and loose where it is not; with ``anchor_metric="joint"``
  and a ``joint_gaussian`` start, Lambda is its precision of all of a take's hidden entries at
  once (`baselines.TakePrecision`): it also knows that neighbouring hidden frames move together,
  so it stops fast wiggles along a gap and lets slow drifts through;
  ``interior_anchor`` weighs the entries of interior gaps (observed on both sides) apart from
  those of gaps at a take's edge;
  ``bone`` * sum of squared bone-length deviations (cm^2) from each take's observed bone
  lengths keeps the skeleton rigid;
* ``objective="local"``: the history each frame is conditioned on is held fixed at the current
  iterate (detached), so a hidden entry is scored only as a frame -- by the forward model given
  its past and the reverse model given its future -- and never by how it conditions later
  frames (the pathway through which likelihood ascent can make a future "easier" with an
  implausible past: on the paper protocol, joint forward-only ascent took the right arm from
  1.54 to 7.7 cm off in 150 steps on validation); ``interior_objective`` sets it apart for the
  entries of interior gaps, whose conditioning of the observed frames after them may be scored
  ("joint") while a take's edges stay "local";
* ``min_gap``: interior gaps shorter than this keep their start (the likelihood only refines
  edges and longer gaps).

`chosen.MAP_SETTINGS` / `map_config.chosen_map_config` hold the settings chosen on validation per
model kind (a shipped checkpoint may carry its own, ``map_settings`` in its info); the CLI uses
them for every field ``--map-set`` does not name.  The objective of a batch is built by
`map_objective.build_objective`; this module checks the inputs, splits the takes into batches
(side by side with ``workers``) and steps Adam on each.

Cost: only frames whose likelihood depends on a hidden entry are scored.  Each take is cropped
to the span of its hidden frames plus H frames on both sides (the training windows start from
a zero recurrent state too, so a crop is in distribution), and the crops of a batch share one
length.  Adam with a step size in cm; the best iterate per take (by the objective) is kept, so
the result is never worse than the start *by the objective*; whether it is better by the error
against ground truth is what docs/RESULTS.md measures (choose the settings on validation).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..errors import GraphMoGlowError
from ..features import n_joints_of, split
from .map_config import MapConfig, MapReport
from .map_objective import Objective, bone_pairs, build_objective, crops, short_runs
from .mirror import mirror_average, mirrored_takes
from .side_processes import SideProcesses, forks_here


def map_impute(model: Any, clips: np.ndarray, hidden: np.ndarray, start: np.ndarray,
               config: MapConfig | None = None, record: tuple[int, ...] = (),
               start_precision: Any = None) -> tuple[np.ndarray, MapReport]:
    """Fill the hidden markers of `clips` by maximising the take's log-likelihood.

    Arguments:
        model: a trained `MotionFlow` (its device and dtype are used throughout), or a
            `density.MapDensity` (flows and weights per direction).
        clips: (N, T, D) features, cm; hidden entries are ignored.
        hidden: (N, T, M) bool, True = hidden.
        start: (N, T, D) a complete take to start from (its observed entries are ignored).
        config: `MapConfig`.
        record: iterations at which to keep the best iterate so far (``report.snapshots``):
            one run then scores several iteration budgets (for choosing `steps` on validation).
        start_precision: for ``anchor_metric="gaussian"``, the start's `baselines.FramePrecision`
            (``fill_as(..., "frame")`` of ``st_gaussian`` / ``joint_gaussian`` under the same
            `hidden`); for "joint", its `baselines.TakePrecision` (``joint_gaussian``'s
            ``fill_as(..., "take")``).

    Returns the filled clips (observed entries and controls bit-identical to `clips`) and a
    `MapReport`.
    """
    cfg = config or MapConfig()
    cfg.validate()
    clips = np.asarray(clips)
    n, t_len, d = clips.shape
    m = n_joints_of(d)
    if hidden.shape != (n, t_len, m) or start.shape != clips.shape:
        raise GraphMoGlowError(f"map: hidden {hidden.shape} / start {start.shape} do not fit clips {clips.shape}")
    h = model.history
    if t_len <= h:
        raise GraphMoGlowError(f"map needs takes longer than the history ({h} frames), got {t_len}")
    if not np.isfinite(split(start)[0][hidden]).all():
        raise GraphMoGlowError("map: the start holds NaN/inf at hidden markers")
    interior = short_runs(hidden, t_len + 1)  # every interior run
    weight = np.where(interior, cfg.anchor if cfg.interior_anchor is None else cfg.interior_anchor, cfg.anchor)
    if cfg.uses_precision:
        _check_precision(cfg.anchor_metric, start_precision, hidden)
    else:
        start_precision = None
    report = MapReport(np.zeros(n), np.zeros(n))
    out, clips, hidden, start_precision = _keep_short_gaps(clips, hidden, start, start_precision, cfg, m)
    if not hidden.any():
        report.snapshots = {k: out.copy() for k in record}
        return out, report
    rows, own = gap_clusters(hidden, 2 * h + SEPARATE_FRAMES)
    if len(rows) > n:  # far-apart gaps of a take: each optimised as its own crop, side by side
        return _by_cluster(model, clips, hidden, start, cfg, record, start_precision, rows, own, out, report)
    which = mirrored_takes(hidden, cfg.mirror) if cfg.steps > 0 else np.zeros(n, bool)
    if which.any():  # these takes and their mirror images, the two fills averaged
        return mirror_average(map_impute, model, clips, hidden, start, cfg, which, record, start_precision)
    starts, length = crops(hidden, h)
    bones = bone_pairs(model.skeleton.parents)
    slices = batch_slices(n, cfg.batch_size, 1 if (side_by_side := directions_side_by_side(cfg, n)) else cfg.workers)
    report.bf16 = runs_bf16(cfg, slices)

    def run(sl: slice, pool: Any = None):
        if start_precision is None:
            prec = None
        elif cfg.anchor_metric == "joint":
            prec = start_precision.matrices[sl]
        else:
            prec = (start_precision.group[sl], start_precision.blocks)
        objective = build_objective(model, clips[sl], hidden[sl], start[sl], starts[sl], length, bones, cfg, prec,
                                    weight[sl], interior[sl], pool)
        return ascend(objective, cfg, record)

    for sl, (filled, obj0, obj1, iters, snaps, trace) in _run_batches(model, run, slices, cfg, side_by_side):
        _merge(out, sl, hidden, filled, m)
        for k, poses in snaps.items():
            if k not in report.snapshots:
                report.snapshots[k] = clips.copy()
            _merge(report.snapshots[k], sl, hidden, poses, m)
        report.start_objective[sl], report.final_objective[sl] = obj0, obj1
        report.iterations.append(iters)
        report.traces.append(trace)
    return out, report


def _keep_short_gaps(clips, hidden, start, start_precision, cfg, m):
    """The result so far, and what is left to fill: interior gaps shorter than `cfg.min_gap` keep
    their start, written into the result now and then seen as observed."""
    out = clips.copy()
    kept = short_runs(hidden, cfg.min_gap)
    if kept.any():
        _merge(out, slice(None), kept, split(start)[0], m)
        if cfg.anchor_metric == "joint" and start_precision is not None:  # the rest given the kept
            start_precision = start_precision.restrict(hidden, hidden & ~kept)
        clips, hidden = out.copy(), hidden & ~kept
    return out, clips, hidden, start_precision


def batch_slices(n: int, batch_size: int, workers: int = 1) -> list[slice]:
    """Consecutive batches of at most `batch_size` takes; with several workers, as many batches
    as a multiple of `workers`, of equal sizes, so that no worker waits for another's
    last batch (174 takes, 64 a batch, 2 workers: 4 x 44, not 64 + 64 + 46)."""
    count = -(-n // batch_size)
    if workers > 1:
        count = min(n, -(-count // workers) * workers)
    size = max(1, -(-n // max(1, count)))
    return [slice(b0, min(n, b0 + size)) for b0 in range(0, n, size)]


#: observed frames beyond twice the history that separate two gaps of a take for `map` to fill
#: them as separate crops (the joint Gaussian's window couples frames 12 apart: 2 x 12)
SEPARATE_FRAMES = 24


def gap_clusters(hidden: np.ndarray, min_sep: int) -> tuple[np.ndarray, np.ndarray]:
    """The take (R,) of each cluster of hidden frames -- runs separated by more than `min_sep`
    frames with nothing hidden -- and its hidden entries (R, T, M) (one row per take if none is)."""
    rows, own = [], []
    for i, take in enumerate(hidden):
        frames = np.flatnonzero(take.any(axis=-1))
        if not len(frames):
            continue
        cuts = np.flatnonzero(np.diff(frames) > min_sep)
        for first, last in zip(np.r_[frames[0], frames[cuts + 1]], np.r_[frames[cuts], frames[-1]]):
            mine = np.zeros_like(take)
            mine[first : last + 1] = take[first : last + 1]
            rows.append(i)
            own.append(mine)
    return np.asarray(rows, dtype=np.int64), np.stack(own) if own else np.zeros((0,) + hidden.shape[1:], bool)


def _by_cluster(model, clips, hidden, start, cfg, record, start_precision, rows, own, out, report):
    """`map_impute` on one row per gap cluster (the take's other gaps at their start values,
    outside the row's crop), merged back into the takes."""
    m = hidden.shape[-1]
    other = np.repeat(hidden[rows] & ~own, 3, axis=-1)
    sub = clips[rows].copy()
    sub[..., : 3 * m] = np.where(other, start[rows][..., : 3 * m], sub[..., : 3 * m])
    prec = None if start_precision is None else start_precision.takes(rows)
    if prec is not None and cfg.anchor_metric == "joint":  # each cluster's block: its precision given the rest
        prec = prec.restrict(hidden[rows], own)
    filled, rep = map_impute(model, sub, own, start[rows], cfg, record, prec)
    snaps = {k: clips.copy() for k in rep.snapshots}
    for r, i in enumerate(rows):
        for target, source in ((out, filled), *((snaps[k], v) for k, v in rep.snapshots.items())):
            pose = split(target[i])[0].copy()
            pose[own[r]] = split(source[r])[0][own[r]]
            target[i, :, : 3 * m] = pose.reshape(pose.shape[0], 3 * m)
    report.snapshots = snaps
    np.add.at(report.start_objective, rows, rep.start_objective)
    np.add.at(report.final_objective, rows, rep.final_objective)
    report.iterations, report.traces, report.bf16 = rep.iterations, rep.traces, rep.bf16
    return out, report


#: the batch size (takes) from which `map` keeps bf16 when asked for it: below, the fixed cost of
#: casting the frozen weights at every call outweighs bf16's faster arithmetic, and the batches
#: run in fp32 (benchmarks/bench_map_precision.py: batch 4 fp32 0.63x bf16's time, batch 16
#: bf16 0.55-0.77x fp32's, AMX Xeon, one thread)
BF16_MIN_BATCH = 12


def runs_bf16(cfg: MapConfig, slices: list[slice]) -> bool:
    """Whether batches `slices` run in bf16: asked for, and at least `BF16_MIN_BATCH` takes a batch."""
    return bool(cfg.bf16 and slices and max(sl.stop - sl.start for sl in slices) >= BF16_MIN_BATCH)


#: a job of fewer takes than this per thread runs each batch's two time directions side by side
#: (`directions_side_by_side`) rather than its batches: a few takes make too few batches to keep
#: the threads busy, and a small batch costs about what a larger one does.  2 threads, 60
#: iterations (benchmarks/bench_map_sides.py): 0.67x the time for one take, 0.73-0.80x for 4,
#: 1.02-1.03x for 12 (one bf16 batch against two fp32 ones)
SIDES_MAX_TAKES = 6


def directions_side_by_side(cfg: MapConfig, n: int) -> bool:
    """Whether a job of `n` takes scores each batch's forward and reversed terms side by side (two
    forked processes or threads, one torch thread each) instead of running `cfg.workers` batches
    side by side: both
    directions are scored, two threads are there (``workers`` >= 2, or torch's own threads with
    one worker), and there are fewer than `SIDES_MAX_TAKES` takes per thread."""
    threads = cfg.workers if cfg.workers > 1 else torch.get_num_threads()
    return cfg.directions == "both" and threads >= 2 and n < SIDES_MAX_TAKES * threads


#: (run, slices) for the worker processes `_worker_pool` forks (they inherit it, and the model)
_FORKED: Any = None


def _forked(i: int) -> Any:
    """A forked worker's batch `i` (one torch thread: OpenMP is not entered after a fork)."""
    torch.set_num_threads(1)
    run, slices = _FORKED
    return run(slices[i])


def _worker_pool(model: Any, run: Any, slices: list[slice], workers: int) -> tuple[Any, Any]:
    """(pool, results) of `run` over `slices` on `workers` side by side: forked processes where
    the OS forks and the model is on the CPU, else threads.  Threads share Python's lock over
    the many small calls of an iteration: 88 windows on 2 cores ran 1.5-1.8x faster than on one
    thread, forked processes 1.7-2.1x (docs/log/round-12.md); the fills are the same bit for bit."""
    global _FORKED
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    if forks_here(model):
        _FORKED = (run, slices)
        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"))
        return pool, pool.map(_forked, range(len(slices)))
    pool = ThreadPoolExecutor(workers)
    return pool, pool.map(run, slices)


def _run_batches(model: Any, run: Any, slices: list[slice], cfg: MapConfig, side_by_side: bool = False):
    """Yield (slice, `run(slice)`) for every batch, one after another or `cfg.workers` side by
    side (one torch thread each, `_worker_pool`) -- or, with `side_by_side`, one after another
    with each batch's two directions side by side (`run(slice, pool)`, a `SideProcesses` or two
    threads) -- with the model frozen in eval mode at `cfg.bf16` (fp32 where the batches are
    smaller than `BF16_MIN_BATCH`) meanwhile; everything is restored afterwards."""
    was_training = model.training
    grads = [p.requires_grad for p in model.parameters()]
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    bf16_before = model.bf16
    model.set_bf16(runs_bf16(cfg, slices))
    threads, pool = torch.get_num_threads(), None
    try:
        from concurrent.futures import ThreadPoolExecutor

        if side_by_side:  # two direction processes (or threads) share the workers' (or torch's) threads
            torch.set_num_threads(max(1, (cfg.workers if cfg.workers > 1 else threads) // 2))
            pool = SideProcesses() if forks_here(model) else ThreadPoolExecutor(2)
            results = (run(sl, pool) for sl in slices)
        elif cfg.workers == 1:
            results = map(run, slices)
        else:
            torch.set_num_threads(1)
            pool, results = _worker_pool(model, run, slices, cfg.workers)
        if cfg.progress:
            from tqdm import tqdm

            results = tqdm(results, desc="map", unit="batch", total=len(slices))
        yield from zip(slices, results)
    finally:
        global _FORKED
        _FORKED = None
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        torch.set_num_threads(threads)
        for p, g in zip(model.parameters(), grads):
            p.requires_grad_(g)
        model.set_bf16(bf16_before)
        model.train(was_training)


def _check_precision(metric: str, precision: Any, hidden: np.ndarray) -> None:
    """The start's precision must be the kind `metric` reads and fit `hidden` (N, T, M)."""
    from .baselines.precision import FramePrecision, TakePrecision

    n, t_len, m = hidden.shape
    if metric == "gaussian":
        if not isinstance(precision, FramePrecision):
            raise GraphMoGlowError("map: the gaussian anchor needs the start's per-frame precision "
                                   "(a st_gaussian or joint_gaussian start's fill_with_precision)")
        if precision.group.shape != (n, t_len) or precision.blocks.shape[1:] != (3 * m, 3 * m):
            raise GraphMoGlowError("map: the start's precision does not fit the clips")
    else:
        if not isinstance(precision, TakePrecision):
            raise GraphMoGlowError("map: the joint anchor needs the start's joint precision "
                                   "(a joint_gaussian start's fill_with_joint_precision)")
        sizes = [q.shape[0] for q in precision.matrices]
        if sizes != list(hidden.sum(axis=(1, 2)) * 3):
            raise GraphMoGlowError("map: the start's joint precision does not fit the hidden markers")


def _merge(out: np.ndarray, sl: slice, hidden: np.ndarray, poses: np.ndarray, m: int) -> None:
    """Write the hidden entries of `poses` (B, T, M, 3) into rows `sl` of `out` (N, T, D)."""
    pose = split(out[sl])[0].copy()
    pose[hidden[sl]] = poses[hidden[sl]]
    out[sl, :, : 3 * m] = pose.reshape(*pose.shape[:2], 3 * m)


def ascend(objective: Objective, cfg: MapConfig, record: tuple[int, ...]):
    """Adam on one batch's `objective`, keeping each take's best iterate: returns the (B, T, M, 3)
    poses (filled where hidden), the start and final objectives per take, the iterations run,
    the recorded snapshots and the trace of the best objective (nats per hidden entry)."""
    x0, mask, obs, n_hidden = objective.x0, objective.mask, objective.obs, objective.n_hidden
    param = x0.clone().requires_grad_(True)
    b = x0.shape[0]
    opt = torch.optim.Adam([param], lr=cfg.lr)
    best = param.detach().clone()
    best_obj = torch.full((b,), -torch.inf, device=x0.device, dtype=x0.dtype)
    obj0 = None
    snaps: dict[int, np.ndarray] = {}
    history: list[float] = []
    iters = 0
    for it in range(cfg.steps + 1):
        last = it == cfg.steps
        with torch.set_grad_enabled(not last):
            obj = objective(param)  # scores the current iterate
        value = obj.detach()
        if obj0 is None:
            obj0 = value.clone()
        better = value > best_obj
        best = torch.where(better[:, None, None, None], param.detach(), best)
        best_obj = torch.where(better, value, best_obj)
        history.append(float(best_obj.sum()))
        if it in record:
            snaps[it] = torch.where(mask, best, obs).detach().cpu().numpy()
        converged = (it >= cfg.min_steps and len(history) > cfg.patience
                     and (history[-1] - history[-1 - cfg.patience]) / n_hidden < cfg.tol)
        if last or converged or not obj.requires_grad:  # no gradient reaches a hidden entry: it stays
            break
        opt.zero_grad(set_to_none=True)
        (-obj.sum()).backward()
        opt.step()
        iters = it + 1
    pose = torch.where(mask, best, obs).detach().cpu().numpy()
    for k in record:  # stopped early: later budgets end where the run ended
        snaps.setdefault(k, pose)
    uncrop = objective.uncrop
    return (uncrop(pose), obj0.cpu().numpy(), best_obj.cpu().numpy(), iters, {k: uncrop(v) for k, v in snaps.items()},
            np.asarray(history) / n_hidden)
