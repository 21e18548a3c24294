"""Exact-likelihood gap filling (``reconstruct --procedure map``): the missing entries that
maximise the flow's log-likelihood of the take.

Where it sits: `reconstruct` calls `map_impute` with a trained flow (`models.MotionFlow`), a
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

`MODEL_DEFAULTS` / `default_config` hold the settings chosen on validation per model kind (a
shipped checkpoint may carry its own, ``map_settings``); the CLI and `reconstruct.reconstruct`
use them for every ``--map-*`` value not given.

Cost: only frames whose likelihood depends on a hidden entry are scored.  Each take is cropped
to the span of its hidden frames plus H frames on both sides (the training windows start from
a zero recurrent state too, so a crop is in distribution), and the crops of a batch share one
length.  Adam with a step size in cm; the best iterate per take (by the objective) is kept, so
the result is never worse than the start *by the objective*; whether it is better by the error
against ground truth is what docs/RESULTS.md measures (choose the settings on validation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .errors import GraphMoGlowError
from .features import n_joints_of, reverse, split

DIRECTIONS = ("forward", "both")
OBJECTIVES = ("joint", "local")
ANCHOR_METRICS = ("euclidean", "gaussian", "joint")

#: Per-model settings, chosen on the Bandai validation split for the 30-minute ``cpu``-preset
#: checkpoints from the joint Gaussian start (docs/RESULTS.md, rounds 6-7; scripts/choose_map.py).
#: Both: Adam steps of 0.1 cm, a bone prior, and the joint anchor (the start's own density of all
#: hidden entries at once) at weight 3 for gaps at a take's edge and 10 for gaps observed on both
#: sides (weights from {3, 10, 30}); the local objective at a take's edges; every step is run
#: (``tol`` 0), as on validation: under the joint anchor the first Adam steps cost more than they
#: gain, and an early stop without ``min_steps`` took that for convergence.
#: MG: 250 steps (round 6), and the joint objective inside gaps (round 7: scoring how a hidden
#: entry conditions the observed frames after it gained 0-5 % there; at a take's edge it lost 3 %).
#: STMG: 100 steps, local everywhere (round 7; its right arm drifts back after 50 on the paper
#: protocol, its left leg gains until 100).  On validation neither is worse than its start in any
#: setting checked.  SMG was not chosen: 0 steps, i.e. `map` returns its start.  Fields not named
#: take `MapConfig`'s defaults.
MODEL_DEFAULTS: dict[str, dict] = {
    "mg": {"steps": 250, "objective": "local", "interior_objective": "joint", "anchor": 3.0, "anchor_metric": "joint",
           "interior_anchor": 10.0, "bone": 10.0, "min_gap": 0, "tol": 0.0},
    "smg": {"steps": 0},
    "stmg": {"steps": 100, "objective": "local", "anchor": 3.0, "anchor_metric": "joint", "interior_anchor": 10.0,
             "bone": 10.0, "min_gap": 0, "tol": 0.0},
}


#: The start `map`'s settings were chosen from: the joint spatio-temporal Gaussian with the
#: window and ridge chosen on validation (`baselines.VALIDATED`, scripts/choose_joint_gaussian.py),
#: fitted on a training split.
DEFAULT_START = "joint_gaussian:half_width=12,ridge_cm2=1e-4"


def default_config(model: Any, **overrides) -> "MapConfig":
    """The `MapConfig` chosen on validation for `model` -- a loaded model whose checkpoint
    carries its own ``map_settings`` (shipped models, `checkpoint.export_weights`), else its
    kind's `MODEL_DEFAULTS` -- or for a kind ("mg", "smg", "stmg"); `overrides` (not None) on top."""
    kind = model if isinstance(model, str) else model.config.model
    own = None if isinstance(model, str) else getattr(model, "map_settings", None)
    settings = {**(own if own is not None else MODEL_DEFAULTS.get(kind, {"steps": 0})),
                **{k: v for k, v in overrides.items() if v is not None}}
    return MapConfig(**settings)


@dataclass
class MapConfig:
    """Settings of `map_impute` (the CLI's ``--map-*`` flags share these defaults).

    Arguments:
        steps: Adam iterations at most.
        lr: Adam's step size (cm).
        directions: "forward" or "both" (forward + time-reversed likelihood).
        objective: "joint" (the take's exact log-likelihood: a hidden entry is scored where it
            is a frame and where it conditions later frames) or "local" (the conditioning is
            held fixed at each iterate, so a hidden entry is scored only as a frame: by the
            forward model given its past and, with "both", the reverse model given its future).
        interior_objective: the objective for entries of interior gaps (observed on both sides);
            None = `objective`.  With "joint" inside and "local" at the edges, a hidden entry
            inside a gap is also scored by how it conditions the observed frames after it.
        anchor: weight (nats per cm^2) of |X - start|^2 ("euclidean"), or of the start's own
            negative log-density 1/2 (X - start)^T Lambda (X - start) ("gaussian").
        anchor_metric: "euclidean", "gaussian" or "joint" (the last two need `map_impute`'s
            ``start_precision``).
        interior_anchor: the anchor's weight for entries of interior gaps (hidden runs of a
            marker with observed frames on both sides); None = `anchor`.  The per-frame gaussian
            anchor ignores how strongly neighbouring hidden frames are correlated, which matters
            most where a gap is pinned on both sides (docs/RESULTS.md, round 5).
        bone: weight (nats per cm^2) of the squared bone-length deviations.
        min_gap: interior hidden runs of a marker (observed on both sides) shorter than this
            many frames keep their start: on short gaps an interpolation from both sides beats
            what the likelihood moves it to (docs/RESULTS.md); 0 = none.
        tol: early stop when no take's objective improved by more than `tol` nats per hidden
            entry over the last `patience` iterations; 0 = run every step.
        patience: see `tol`.
        min_steps: the early stop is not checked before this many iterations (under the
            gaussian and joint anchors the first Adam steps lower the objective, which an
            early stop would take for convergence).
        batch_size: takes optimised together.
        workers: batches optimised side by side, one thread each (the takes split evenly over
            them, at most `batch_size` a batch); on a 2-core CPU 2 beats one batch on 2 threads,
            whose kernels are too small to share (benchmarks/bench_map.py).
        bf16: bfloat16 autocast in the model's LSTMs / graph convolutions.
        progress: a tqdm bar over batches.
    """

    steps: int = 60
    lr: float = 0.1
    directions: str = "both"
    objective: str = "joint"
    interior_objective: str | None = None
    anchor: float = 0.0
    anchor_metric: str = "euclidean"
    interior_anchor: float | None = None
    bone: float = 0.0
    min_gap: int = 0
    tol: float = 1e-4
    patience: int = 10
    min_steps: int = 0
    batch_size: int = 64
    workers: int = 1
    bf16: bool = False
    progress: bool = False

    @property
    def uses_precision(self) -> bool:
        """Whether the anchor reads the start's precision (the gaussian or joint metric, weighted)."""
        return self.anchor_metric != "euclidean" and (self.anchor > 0 or (self.interior_anchor or 0) > 0)

    def validate(self) -> None:
        if self.directions not in DIRECTIONS:
            raise GraphMoGlowError(f"map directions must be one of {', '.join(DIRECTIONS)}, got {self.directions!r}")
        for name, value in (("objective", self.objective), ("interior objective", self.interior_objective)):
            if value not in OBJECTIVES and not (name != "objective" and value is None):
                raise GraphMoGlowError(f"map {name} must be one of {', '.join(OBJECTIVES)}, got {value!r}")
        if self.anchor_metric not in ANCHOR_METRICS:
            raise GraphMoGlowError(f"map anchor metric must be one of {', '.join(ANCHOR_METRICS)}, "
                                   f"got {self.anchor_metric!r}")
        if (self.steps < 0 or self.lr <= 0 or self.batch_size < 1 or self.patience < 1 or self.min_steps < 0
                or self.workers < 1):
            raise GraphMoGlowError("map needs steps >= 0, lr > 0, batch_size >= 1, patience >= 1, min_steps >= 0, "
                                   "workers >= 1")
        if self.anchor < 0 or self.bone < 0 or (self.interior_anchor or 0) < 0:
            raise GraphMoGlowError("map prior weights must be >= 0")
        if self.min_gap < 0:
            raise GraphMoGlowError("map min_gap must be >= 0 frames")


@dataclass
class MapReport:
    """What the optimisation did: per take the objective (nats) at the start and at the end,
    the iterations run per batch, and per batch the trace of its best objective (nats per
    hidden entry, summed over its takes) at every iteration -- what the early stop reads."""

    start_objective: np.ndarray
    final_objective: np.ndarray
    iterations: list[int] = field(default_factory=list)
    traces: list[np.ndarray] = field(default_factory=list)
    #: iteration -> (N, T, D) the result had the run stopped there (``record=`` of `map_impute`)
    snapshots: dict[int, np.ndarray] = field(default_factory=dict)


def _crops(hidden: np.ndarray, h: int) -> tuple[np.ndarray, int]:
    """Start frame per take and the shared crop length: the span of hidden frames +- H."""
    n, t_len, _ = hidden.shape
    any_t = hidden.any(axis=2)
    first = np.where(any_t.any(1), any_t.argmax(1), 0)
    last = np.where(any_t.any(1), t_len - any_t[:, ::-1].argmax(1), 0)
    length = int(min(t_len, max(int((last - first).max(initial=0)) + 2 * h, h + 1)))
    starts = np.clip(first - h, 0, t_len - length)
    return starts.astype(np.int64), length


def short_runs(hidden: np.ndarray, min_len: int) -> np.ndarray:
    """(N, T, M) bool: the hidden entries whose run along time (per take and marker) is interior
    (not touching the first or last frame) and shorter than `min_len` frames."""
    n, t_len, m = hidden.shape
    out = np.zeros((n * m, t_len), dtype=bool)
    if min_len <= 1 or not hidden.any():
        return out.reshape(n, m, t_len).transpose(0, 2, 1)
    series = hidden.transpose(0, 2, 1).reshape(n * m, t_len).astype(np.int8)
    edges = np.diff(np.pad(series, ((0, 0), (1, 1))), axis=1)
    (rows, begin), (_, end) = np.nonzero(edges == 1), np.nonzero(edges == -1)  # row-major: they pair up
    for r, a, b in zip(rows, begin, end):
        if b - a < min_len and a > 0 and b < t_len:
            out[r, a:b] = True
    return out.reshape(n, m, t_len).transpose(0, 2, 1)


def _bone_pairs(parents: Any) -> tuple[np.ndarray, np.ndarray]:
    child = np.array([j for j, p in enumerate(parents) if p >= 0], dtype=np.int64)
    return child, np.array([parents[j] for j in child], dtype=np.int64)


def map_impute(model: Any, clips: np.ndarray, hidden: np.ndarray, start: np.ndarray,
               config: MapConfig | None = None, record: tuple[int, ...] = (),
               start_precision: Any = None) -> tuple[np.ndarray, MapReport]:
    """Fill the hidden markers of `clips` by maximising the take's log-likelihood.

    Arguments:
        model: a trained `MotionFlow` (its device and dtype are used throughout).
        clips: (N, T, D) features, cm; hidden entries are ignored.
        hidden: (N, T, M) bool, True = hidden.
        start: (N, T, D) a complete take to start from (its observed entries are ignored).
        config: `MapConfig`.
        record: iterations at which to keep the best iterate so far (``report.snapshots``):
            one run then scores several iteration budgets (for choosing `steps` on validation).
        start_precision: for ``anchor_metric="gaussian"``, the start's `baselines.FramePrecision`
            (``fill_with_precision`` of ``st_gaussian`` / ``joint_gaussian`` under the same
            `hidden`); for "joint", its `baselines.TakePrecision` (``joint_gaussian``'s
            ``fill_with_joint_precision``).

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
    out = clips.copy()
    report = MapReport(np.zeros(n), np.zeros(n))
    kept = short_runs(hidden, cfg.min_gap)
    if kept.any():  # short gaps keep their start: written now, then seen as observed
        _merge(out, slice(None), kept, split(start)[0], m)
        if cfg.anchor_metric == "joint" and start_precision is not None:  # the rest given the kept
            start_precision = start_precision.restrict(hidden, hidden & ~kept)
        clips, hidden = out.copy(), hidden & ~kept
    if not hidden.any():
        report.snapshots = {k: out.copy() for k in record}
        return out, report
    starts, length = _crops(hidden, h)
    child, parent = _bone_pairs(model.skeleton.parents)
    size = cfg.batch_size if cfg.workers == 1 else max(1, min(cfg.batch_size, -(-n // cfg.workers)))
    slices = [slice(b0, min(n, b0 + size)) for b0 in range(0, n, size)]
    was_training = model.training
    grads = [p.requires_grad for p in model.parameters()]
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    bf16_before = model.bf16
    model.set_bf16(cfg.bf16)
    threads, pool = torch.get_num_threads(), None

    def run(sl: slice):
        if start_precision is None:
            prec = None
        elif cfg.anchor_metric == "joint":
            prec = start_precision.matrices[sl]
        else:
            prec = (start_precision.group[sl], start_precision.blocks)
        return _optimise(model, clips[sl], hidden[sl], start[sl], starts[sl], length, (child, parent), cfg, record,
                         prec, weight[sl], interior[sl])

    try:
        if cfg.workers == 1:
            results = map(run, slices)
        else:  # batches side by side, one thread each (torch releases the GIL inside its kernels)
            from concurrent.futures import ThreadPoolExecutor

            torch.set_num_threads(1)
            pool = ThreadPoolExecutor(cfg.workers)
            results = pool.map(run, slices)
        if cfg.progress:
            from tqdm import tqdm

            results = tqdm(results, desc="map", unit="batch", total=len(slices))
        for sl, (filled, obj0, obj1, iters, snaps, trace) in zip(slices, results):
            _merge(out, sl, hidden, filled, m)
            for k, poses in snaps.items():
                if k not in report.snapshots:
                    report.snapshots[k] = clips.copy()
                _merge(report.snapshots[k], sl, hidden, poses, m)
            report.start_objective[sl], report.final_objective[sl] = obj0, obj1
            report.iterations.append(iters)
            report.traces.append(trace)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        torch.set_num_threads(threads)
        for p, g in zip(model.parameters(), grads):
            p.requires_grad_(g)
        model.set_bf16(bf16_before)
        model.train(was_training)
    return out, report


def _check_precision(metric: str, precision: Any, hidden: np.ndarray) -> None:
    """The start's precision must be the kind `metric` reads and fit `hidden` (N, T, M)."""
    from .baselines import FramePrecision, TakePrecision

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


def _optimise(model: Any, clips: np.ndarray, hidden: np.ndarray, start: np.ndarray, starts: np.ndarray,
              length: int, bones: tuple[np.ndarray, np.ndarray], cfg: MapConfig, record: tuple[int, ...],
              precision: Any, weight: np.ndarray, interior: np.ndarray):
    """One batch: returns the (B, T, M, 3) poses (filled where hidden), the start and final
    objectives per take, the iterations run, the recorded snapshots and the trace of the best
    objective (nats per hidden entry)."""
    b, _, d = clips.shape
    m = n_joints_of(d)
    ref = model.mean
    dev, dt = ref.device, ref.dtype
    frames = starts[:, None] + np.arange(length)[None]  # (B, L) frame of each crop position
    rows = np.arange(b)[:, None]
    crop = clips[rows, frames]  # (B, L, D)
    crop_hidden = hidden[rows, frames]  # (B, L, M)
    pose_obs = split(crop)[0]
    pose_start = np.where(crop_hidden[..., None], split(start[rows, frames])[0], pose_obs)
    control = torch.as_tensor(split(crop)[1], device=dev, dtype=dt)
    rev_control = None
    if cfg.directions == "both":
        # the step into each crop's first frame, where the take has a frame before it
        rev = np.stack([reverse(crop[i], before=None if starts[i] == 0 else split(clips[i, starts[i] - 1])[1])
                        for i in range(b)])
        rev_control = torch.as_tensor(split(rev)[1], device=dev, dtype=dt)
    mask = torch.as_tensor(crop_hidden, device=dev)[..., None]
    obs = torch.as_tensor(pose_obs, device=dev, dtype=dt)
    x0 = torch.as_tensor(pose_start, device=dev, dtype=dt)
    param = x0.clone().requires_grad_(True)
    child_np, parent_np = bones
    child, parent = torch.as_tensor(child_np, device=dev), torch.as_tensor(parent_np, device=dev)
    # Reference bone lengths: each take's median over frames where both ends are observed.
    seen = ~(crop_hidden[:, :, child_np] | crop_hidden[:, :, parent_np])
    lengths = np.linalg.norm(pose_obs[:, :, child_np] - pose_obs[:, :, parent_np], axis=-1)
    ref_len = np.nanmedian(np.where(seen, lengths, np.nan), axis=1)
    ref_len = torch.as_tensor(np.nan_to_num(ref_len, nan=0.0), device=dev, dtype=dt)
    bone_known = torch.as_tensor(seen.any(axis=1), device=dev)
    n_hidden = max(1, int(crop_hidden.sum()) * 3)
    w = weight[rows, frames]  # (B, L, M) the anchor's weight per entry
    anchored = bool((w * crop_hidden).any())
    root_w = torch.as_tensor(np.sqrt(w), device=dev, dtype=dt)[..., None]  # (B, L, M, 1)
    lam = joint = None
    if cfg.anchor_metric == "joint" and precision is not None:  # one sparse block-diagonal matrix
        import scipy.sparse

        big = scipy.sparse.block_diag(precision, format="coo")  # sizes checked by `_check_precision`
        sizes = [q.shape[0] for q in precision]
        joint = (torch.sparse_coo_tensor(np.vstack([big.row, big.col]), big.data, big.shape, device=dev,
                                         dtype=torch.float64, check_invariants=True).coalesce(),
                 torch.as_tensor(np.repeat(np.arange(b), sizes), device=dev),
                 mask.expand(b, length, m, 3))
    elif precision is not None:  # (B, L, 3M, 3M): each crop frame's block, zero where nothing is hidden
        group, blocks = precision
        blocks = np.concatenate([blocks, np.zeros((1, *blocks.shape[1:]))])  # index -1: the zero block
        used, index = np.unique(group[rows, frames], return_inverse=True)
        lam = torch.as_tensor(blocks[used], device=dev, dtype=dt)[torch.as_tensor(index.reshape(b, length), device=dev)]

    # Which hidden entries are scored also as conditioning (the "joint" objective): per entry,
    # by its gap's kind; the conditioning of the others is held fixed (detached) per iterate.
    inner_objective = cfg.interior_objective or cfg.objective
    through = np.where(interior[rows, frames], inner_objective == "joint", cfg.objective == "joint") & crop_hidden
    if not through.any():
        keep = keep_rev = "none"
    elif through.sum() == crop_hidden.sum():
        keep = keep_rev = "all"
    else:
        keep = torch.as_tensor(np.concatenate([np.repeat(through, 3, axis=-1), np.zeros((b, length, d - 3 * m), bool)],
                                              axis=-1), device=dev)
        keep_rev = keep.flip(1)  # the reversed take's entries

    def conditioning(x: torch.Tensor, kept: Any) -> torch.Tensor | None:
        """`history_from` for `model.log_prob`: None = x itself (every gradient kept)."""
        if isinstance(kept, str):
            return None if kept == "all" else x.detach()
        return torch.where(kept, x, x.detach())

    def objective(p: torch.Tensor) -> torch.Tensor:
        pose = torch.where(mask, p, obs)
        flat = pose.reshape(b, length, 3 * m)
        fwd = torch.cat([flat, control], dim=-1)
        total = model.log_prob(fwd, history_from=conditioning(fwd, keep)).sum(dim=1)
        if rev_control is not None:
            rev = torch.cat([flat.flip(1), rev_control], dim=-1)
            total = total + model.log_prob(rev, history_from=conditioning(rev, keep_rev)).sum(dim=1)
        if anchored and joint is not None:  # 1/2 (W^1/2 d)^T Q (W^1/2 d) over each take's hidden entries
            q, take_of, entries = joint
            step = ((p - x0) * root_w).expand(b, length, m, 3)[entries].to(torch.float64)
            quad = step * torch.sparse.mm(q, step[:, None])[:, 0]
            total = total - 0.5 * torch.zeros(b, dtype=torch.float64, device=dev).index_add(0, take_of, quad).to(dt)
        elif anchored and lam is not None:  # 1/2 (W^1/2 d)^T Lambda (W^1/2 d), W the per-entry weights
            step = ((p - x0) * mask * root_w).reshape(b, length, 3 * m)
            total = total - 0.5 * torch.einsum("bli,blij,blj->b", step, lam, step)
        elif anchored:
            total = total - ((p - x0) ** 2 * mask * root_w**2).sum(dim=(1, 2, 3))
        if cfg.bone > 0:
            dev_len = (pose[:, :, child] - pose[:, :, parent]).norm(dim=-1) - ref_len[:, None]
            total = total - cfg.bone * (dev_len**2 * bone_known[:, None]).sum(dim=(1, 2))
        return total  # (B,) nats

    opt = torch.optim.Adam([param], lr=cfg.lr)
    best = param.detach().clone()
    best_obj = torch.full((b,), -torch.inf, device=dev, dtype=dt)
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
        if last or converged:
            break
        opt.zero_grad(set_to_none=True)
        (-obj.sum()).backward()
        opt.step()
        iters = it + 1
    def uncrop(crop_pose: np.ndarray) -> np.ndarray:
        full = split(clips.copy())[0]
        full[rows, frames] = crop_pose
        return full

    pose = torch.where(mask, best, obs).detach().cpu().numpy()
    for k in record:  # stopped early: later budgets end where the run ended
        snaps.setdefault(k, pose)
    return (uncrop(pose), obj0.cpu().numpy(), best_obj.cpu().numpy(), iters, {k: uncrop(v) for k, v in snaps.items()},
            np.asarray(history) / n_hidden)


def parse_start(spec: str) -> tuple[str, dict]:
    """A baseline start NAME[:key=value,...] (values in JSON) -> (name, keyword arguments)."""
    import json

    from .baselines import BASELINES

    name, _, opts = spec.partition(":")
    if name not in BASELINES:
        raise GraphMoGlowError(f"--map-start {spec!r}: use fill or one of {', '.join(BASELINES)}")
    try:
        kwargs = {k: json.loads(v) for k, v in (o.split("=", 1) for o in opts.split(",") if o)}
    except (ValueError, json.JSONDecodeError):
        raise GraphMoGlowError(f"--map-start {spec!r}: options are key=value[,key=value]") from None
    return name, kwargs


def baseline_start(spec: str, data_dir: str | None, clips: np.ndarray, hidden: np.ndarray,
                   precision: str | None = None) -> tuple[np.ndarray, Any]:
    """A baseline fill (NAME[:key=value,...]) fitted on the training split of `data_dir`, and
    the precision the anchor metric `precision` reads: "gaussian", the per-frame
    `baselines.FramePrecision` (``st_gaussian``, ``joint_gaussian``); "joint", the
    `baselines.TakePrecision` (``joint_gaussian``); None: no precision (None returned)."""
    from .baselines import make_filler
    from .data import load_prepared

    name, kwargs = parse_start(spec)
    if not data_dir:
        raise GraphMoGlowError(f"--map-start {name} is fitted on training data: give --data DIR (a prepared folder), "
                               "or --map-start fill")
    filler = make_filler(name, **kwargs)
    if precision == "gaussian" and not filler.has_precision:
        raise GraphMoGlowError(f"--map-start {name} has no precision for the gaussian anchor: "
                               "use st_gaussian or joint_gaussian")
    if precision == "joint" and name != "joint_gaussian":
        raise GraphMoGlowError(f"--map-start {name} has no joint precision for the joint anchor: use joint_gaussian")
    filler.fit(load_prepared(data_dir).clips("train"))
    return fill_start(filler, np.where(np.isnan(clips), 0.0, clips), hidden, precision)


def fill_start(filler: Any, clips: np.ndarray, hidden: np.ndarray, metric: str | None) -> tuple[np.ndarray, Any]:
    """A fitted baseline's fill of `clips` under `hidden`, and the precision anchor metric
    `metric` reads ("gaussian": ``fill_with_precision``; "joint": ``fill_with_joint_precision``;
    None or "euclidean": none, None returned)."""
    if metric == "gaussian":
        return filler.fill_with_precision(clips, hidden)
    if metric == "joint":
        return filler.fill_with_joint_precision(clips, hidden)
    return filler.fill(clips, hidden), None
