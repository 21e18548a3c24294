"""`map`'s objective for one batch of takes: the flow's exact log-likelihood of each cropped take
(forward, and time-reversed with ``directions="both"``) minus the priors (the anchor to the start
in its metric, the bone-length prior), as a differentiable function of the hidden entries.

Where it sits: `map_optimise` crops the takes (`crops`), builds one `Objective` per batch with
`build_objective` and steps Adam on it; the maths of each term is in `map_optimise`'s docstring.
Everything is built on the model's device in its dtype (the joint anchor's quadratic in float64).

A direction's likelihood term through which no gradient reaches a hidden entry -- every hidden
entry of the batch lies in the first H frames of the crop (the last H for the reversed take),
where it only conditions later frames, and that conditioning is held fixed (the "local"
objective) -- is scored without autograd: its value still counts (the best iterate is chosen by
the whole objective), its gradient is exactly zero, and its backward pass, most of an
iteration's cost, is skipped (on the paper protocol, every hidden entry is such); an MG scores it
with its constant conditioning projected once, as where a gradient is taken (round 15: without
that value, the best iterate by the ascended terms alone, the right arm's fill was 1.6 % worse on
validation, at 0.66-0.71 of the time).  Likewise, in
each direction the frames before the batch's first hidden frame hold no hidden entry: they are
scored once per batch without autograd and their recurrent state is handed on to the rest at
every iterate (the paper protocol's reversed take: half of its scored frames).  With a pool
(`map_optimise.directions_side_by_side`: a job of a few takes), the two directions are scored
side by side -- in two forked processes (`side_processes.SideProcesses`) or two threads -- each
with its own backward pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from ..features import n_joints_of, reverse, split
from .density import as_density
from .map_config import MapConfig
from .side_processes import SideProcesses


def crops(hidden: np.ndarray, h: int) -> tuple[np.ndarray, int]:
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


def bone_pairs(parents: Any) -> tuple[np.ndarray, np.ndarray]:
    """(child, parent) joint indices of every bone."""
    child = np.array([j for j, p in enumerate(parents) if p >= 0], dtype=np.int64)
    return child, np.array([parents[j] for j in child], dtype=np.int64)


@dataclass
class Objective:
    """One batch's objective (B,) nats as a function of the (B, L, M, 3) cropped poses; `x0` is
    the start, `mask` (B, L, M, 1) the hidden entries, `obs` the observed poses, `n_hidden` the
    hidden coordinates (the early stop's unit), `uncrop` puts a crop back into its takes."""

    fn: Callable[[torch.Tensor], torch.Tensor]
    x0: torch.Tensor
    mask: torch.Tensor
    obs: torch.Tensor
    n_hidden: int
    uncrop: Callable[[np.ndarray], np.ndarray]

    def __call__(self, p: torch.Tensor) -> torch.Tensor:
        return self.fn(p)


def _bone_prior(pose_obs: np.ndarray, crop_hidden: np.ndarray, bones: tuple[np.ndarray, np.ndarray], dev, dt):
    """Reference bone lengths: each take's median over frames where both ends are observed, and
    which bones have one."""
    child_np, parent_np = bones
    seen = ~(crop_hidden[:, :, child_np] | crop_hidden[:, :, parent_np])
    lengths = np.linalg.norm(pose_obs[:, :, child_np] - pose_obs[:, :, parent_np], axis=-1)
    ref_len = np.nanmedian(np.where(seen, lengths, np.nan), axis=1)
    ref_len = torch.as_tensor(np.nan_to_num(ref_len, nan=0.0), device=dev, dtype=dt)
    return ref_len, torch.as_tensor(seen.any(axis=1), device=dev)


def _precisions(precision: Any, cfg: MapConfig, mask: torch.Tensor, group_frames: Any, b: int, length: int, m: int,
                dev, dt) -> tuple[Any, Any]:
    """(lam, joint): the per-frame blocks (B, L, 3M, 3M) of a "gaussian" anchor, or the sparse
    block-diagonal precision of a "joint" one with its take index and entry mask."""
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
        used, index = np.unique(group_frames(group), return_inverse=True)
        lam = torch.as_tensor(blocks[used], device=dev, dtype=dt)[torch.as_tensor(index.reshape(b, length), device=dev)]
    return lam, joint


def _kept_conditioning(cfg: MapConfig, interior: np.ndarray, crop_hidden: np.ndarray, b: int, length: int, d: int,
                       m: int, dev) -> tuple[Any, Any]:
    """Which hidden entries are scored also as conditioning (the "joint" objective), per entry by
    its gap's kind, for the forward and the reversed take: "none", "all" or a (B, L, D) mask."""
    inner_objective = cfg.interior_objective or cfg.objective
    through = np.where(interior, inner_objective == "joint", cfg.objective == "joint") & crop_hidden
    if not through.any():
        return "none", "none"
    if through.sum() == crop_hidden.sum():
        return "all", "all"
    keep = torch.as_tensor(np.concatenate([np.repeat(through, 3, axis=-1), np.zeros((b, length, d - 3 * m), bool)],
                                          axis=-1), device=dev)
    return keep, keep.flip(1)  # the reversed take's entries


#: whether `build_objective` scores a gradient-free direction, and the frames before a
#: direction's first hidden frame, without autograd (False: with it; the tests compare the two)
SKIP_GRADIENT_FREE = True


#: whether `build_objective` lets an MG project its constant conditioning once per batch and
#: direction (`nets.recurrent.SplitConditioning`; False: the whole conditioning at every iterate)
SPLIT_CONDITIONING = True
#: whether a gradient-free direction, scored for its value alone, projects it once too (False:
#: round 13's path, the whole conditioning at every iterate there; the benchmark compares the two)
SPLIT_GRADIENT_FREE = True


def gradient_free_directions(crop_hidden: np.ndarray, h: int, keep: Any, keep_rev: Any) -> tuple[bool, bool]:
    """Whether no gradient reaches the hidden entries (B, L, M) of a batch through its forward,
    and through its reversed, likelihood term: none lies at a scored frame (>= H of that
    direction) and none is scored as conditioning."""
    length = crop_hidden.shape[1]
    forward = isinstance(keep, str) and keep == "none" and not crop_hidden[:, h:].any()
    backward = isinstance(keep_rev, str) and keep_rev == "none" and not crop_hidden[:, : max(0, length - h)].any()
    return forward, backward


def direction_log_prob(model: Any, seq: torch.Tensor, kept: Any, gradient_free: bool, first_hidden: int,
                       heads: dict | None = None) -> torch.Tensor:
    """(B,) the log-likelihood of one direction's take `seq` (B, L, D), differentiable where a
    gradient reaches a hidden entry: none when `gradient_free`; else the frames before
    `first_hidden` (the batch's first frame with a hidden entry) are scored without autograd and
    their recurrent state is handed on (a frame's likelihood depends only on the frames up to it).
    Those frames are all observed, so their score and state are the same at every iterate:
    with a `heads` dict (one per direction and batch) they are computed once and kept there.
    Where `heads` holds ``"varying"`` (B, L, D), the entries an iterate changes, the model also
    projects the rest of its conditioning once (`MotionFlow.encode`'s `varying`), in a
    gradient-free direction too (whose value, not gradient, counts: it picks the best iterate)."""
    h = model.history
    if gradient_free:  # its value still picks the best iterate; the conditioning may be split
        with torch.no_grad():
            return model.log_prob(seq.detach(), varying=_varying(heads, model, 0) if SPLIT_GRADIENT_FREE
                                  else None).sum(dim=1)
    if first_hidden <= h + 1:  # no frame, or one, is scored before the first hidden one: nothing to split off
        return model.log_prob(seq, history_from=_conditioning(seq, kept), varying=_varying(heads, model, 0)).sum(dim=1)
    if heads is not None and id(model) in heads:
        head, state = heads[id(model)]
    else:
        with torch.no_grad():
            head, state = model.log_prob_and_state(seq[:, :first_hidden].detach(), None, None)
        if heads is not None:
            heads[id(model)] = head, state
    tail = seq[:, first_hidden - h :]
    kept_tail = kept if isinstance(kept, str) else kept[:, first_hidden - h :]
    return head.sum(dim=1) + model.log_prob(tail, state=state, history_from=_conditioning(tail, kept_tail),
                                            varying=_varying(heads, model, first_hidden - h)).sum(dim=1)


def _varying(heads: dict | None, model: Any, start: int) -> tuple[torch.Tensor, dict] | None:
    """`MotionFlow.encode`'s `varying` for the take from frame `start` on: the entries an iterate
    changes and the model's cache of its constant conditioning, kept in `heads`."""
    if heads is None or "varying" not in heads:
        return None
    return heads["varying"][:, start:], heads.setdefault(("split", id(model), start), {})


def _weighted(terms: list[tuple[Any, float]], seq: torch.Tensor, kept: Any, gradient_free: bool,
              first_hidden: int, heads: dict | None = None) -> torch.Tensor:
    """(B,) a direction's weighted sum of its flows' `direction_log_prob` (one flow of weight 1: its own)."""
    total = None
    for flow, w in terms:
        term = direction_log_prob(flow, seq, kept, gradient_free, first_hidden, heads)
        term = term if w == 1.0 else w * term
        total = term if total is None else total + term
    return total


def _side(terms: list[tuple[Any, float]], seq_of: Callable[[torch.Tensor], torch.Tensor], kept: Any,
          gradient_free: bool, first_hidden: int, heads: dict, p: torch.Tensor, grad: bool) -> tuple[torch.Tensor, Any]:
    """One direction's (B,) value and its gradient with respect to `p` (None without one), on
    the calling thread (grad mode is thread-local: it is set here from the caller's `grad`)."""
    with torch.set_grad_enabled(grad):
        q = p.detach().requires_grad_(grad)
        value = _weighted(terms, seq_of(q), kept, gradient_free, first_hidden, heads)
        if not value.requires_grad:
            return value.detach(), None
        (g,) = torch.autograd.grad(value.sum(), q)
    return value.detach(), g


def _sides(density: Any, kept: tuple[Any, Any], gradient_free: tuple[bool, bool], first: tuple[int, int],
           reversed_too: bool, take: Callable, pose_of: Callable, pool: Any,
           varying: torch.Tensor | None = None) -> tuple[list[tuple], list[Callable]]:
    """Per direction: its flows, reversed or not, the conditioning kept, gradient-free, first hidden
    frame, and its cache of the frames before that one (`direction_log_prob`'s heads, holding the
    take's `varying` entries (B, L, D), reversed for the reversed take, unless None); and per
    direction its function of (iterate, grad) -> (value, gradient) (`_side`), which a `pool`
    runs.  With `SideProcesses` as the `pool`, one process per direction is forked now, each
    inheriting its function."""
    heads = [{} if varying is None else {"varying": v} for v in (varying, None if varying is None else varying.flip(1))]
    sides = [(density.terms("forward"), False, kept[0], gradient_free[0], first[0], heads[0])]
    if reversed_too:
        sides.append((density.terms("reverse"), True, kept[1], gradient_free[1], first[1], heads[1]))
    fns = [lambda q, grad, s=s: _side(s[0], lambda x: take(pose_of(x), s[1]), *s[2:], q, grad) for s in sides]
    if isinstance(pool, SideProcesses) and len(sides) > 1:
        pool.start(fns)
    return sides, fns


def _likelihood(sides: list[tuple], fns: list[Callable], take: Callable[[torch.Tensor, bool], torch.Tensor],
                p: torch.Tensor, pose: torch.Tensor, pool: Any) -> torch.Tensor:
    """(B,) the directions' log-likelihood terms at `p` (whose complete poses are `pose`, (B, L,
    3M)): one after another, or with a `pool` each direction's function in its own process or
    thread, its gradient computed there and joined here."""
    if pool is None or len(sides) == 1:
        return sum(_weighted(terms, take(pose, rev), kept, free, first, heads)
                   for terms, rev, kept, free, first, heads in sides)
    grad = torch.is_grad_enabled() and p.requires_grad
    if isinstance(pool, SideProcesses):  # each process already holds its direction's function
        return sum(_joined(p, value, g) for value, g in pool(p, grad))
    return sum(_joined(p, *job.result()) for job in [pool.submit(fn, p, grad) for fn in fns])


def _joined(p: torch.Tensor, value: torch.Tensor, g: Any) -> torch.Tensor:
    """`value` (B,) as a function of `p` whose gradient is `g` (a take's value depends on its own
    row of `p` alone): the direction's term, differentiable, without its graph."""
    if g is None:
        return value
    return value + ((p - p.detach()) * g).sum(dim=tuple(range(1, p.dim())))


def _conditioning(x: torch.Tensor, kept: Any) -> torch.Tensor | None:
    """`history_from` for `model.log_prob`: None = x itself (every gradient kept)."""
    if isinstance(kept, str):
        return None if kept == "all" else x.detach()
    return torch.where(kept, x, x.detach())


def build_objective(model: Any, clips: np.ndarray, hidden: np.ndarray, start: np.ndarray, starts: np.ndarray,
                    length: int, bones: tuple[np.ndarray, np.ndarray], cfg: MapConfig, precision: Any,
                    weight: np.ndarray, interior: np.ndarray, pool: Any = None) -> Objective:
    """The `Objective` of one batch: takes `clips` (B, T, D) cm cropped at `starts` to `length`
    frames, `hidden` (B, T, M), the `start` fill, the anchor's per-entry `weight` and the
    `interior` gap entries (B, T, M), and the start's `precision` (a batch's share: the joint
    metric's sparse matrices, or the gaussian metric's (group, blocks)).  With a `pool` (two
    threads, or `SideProcesses`), the forward and the reversed likelihood terms are scored side by
    side, each with its own backward pass (`_side`): the same objective and gradient."""
    b, _, d = clips.shape
    m = n_joints_of(d)
    dev, dt = model.mean.device, model.mean.dtype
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
    child, parent = torch.as_tensor(bones[0], device=dev), torch.as_tensor(bones[1], device=dev)
    ref_len, bone_known = _bone_prior(pose_obs, crop_hidden, bones, dev, dt)
    n_hidden = max(1, int(crop_hidden.sum()) * 3)
    w = weight[rows, frames]  # (B, L, M) the anchor's weight per entry
    anchored = bool((w * crop_hidden).any())
    root_w = torch.as_tensor(np.sqrt(w), device=dev, dtype=dt)[..., None]  # (B, L, M, 1)
    lam, joint = _precisions(precision, cfg, mask, lambda g: g[rows, frames], b, length, m, dev, dt)
    keep, keep_rev = _kept_conditioning(cfg, interior[rows, frames], crop_hidden, b, length, d, m, dev)
    no_grad = (gradient_free_directions(crop_hidden, model.history, keep, keep_rev) if SKIP_GRADIENT_FREE
               else (False, False))

    any_hidden = crop_hidden.any(axis=(0, 2))  # (L,) frames where some take of the batch has a hidden entry
    first = (int(np.argmax(any_hidden)), int(np.argmax(any_hidden[::-1]))) if SKIP_GRADIENT_FREE else (0, 0)

    def take(flat: torch.Tensor, reverse_: bool) -> torch.Tensor:  # (B, L, 3M) poses -> a direction's take
        return torch.cat([flat.flip(1), rev_control], dim=-1) if reverse_ else torch.cat([flat, control], dim=-1)

    def pose_of(q: torch.Tensor) -> torch.Tensor:  # (B, L, 3M) the complete poses at an iterate
        return torch.where(mask, q, obs).reshape(b, length, 3 * m)

    varying = torch.as_tensor(np.concatenate([np.repeat(crop_hidden, 3, axis=-1), np.zeros((b, length, d - 3 * m), bool)],
                                             axis=-1), device=dev) if SPLIT_CONDITIONING else None
    sides, fns = _sides(as_density(model), (keep, keep_rev), no_grad, first, rev_control is not None, take, pose_of,
                        pool, varying)

    def objective(p: torch.Tensor) -> torch.Tensor:
        pose = torch.where(mask, p, obs)
        total = _likelihood(sides, fns, take, p, pose.reshape(b, length, 3 * m), pool)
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

    def uncrop(crop_pose: np.ndarray) -> np.ndarray:
        full = split(clips.copy())[0]
        full[rows, frames] = crop_pose
        return full

    return Objective(objective, x0, mask, obs, n_hidden, uncrop)
