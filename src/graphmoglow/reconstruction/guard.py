"""`map`'s out-of-content guard: a take whose visible motion the model finds unfamiliar keeps its
start (the joint Gaussian's fill), because there the flow's density pulls a fill away from the
truth (issue 22: out of content, `map` was 1.18x its own start).

Where it sits: `job.reconstruct_file` and `experiments/gap_table.py` call `guard_map_fill` after
`map` (the experiments call `apply_guard` with a quantile of their own); the
reference it compares with travels in the checkpoint (``ood_guard`` in its info, written by
`guard_reference` at shipping time, `checkpoint.export_weights`), so the guard needs no data.

The statistic, `typicality`: the flow's mean log-likelihood (nats per pose coordinate) of the
take's frames whose own pose is observed (from frame H on), their history as the start fills it
(``scored`` "observed", round 14).  Round 10's rule scored only frames observed together with their
whole history; a take of many short dropouts has few or none of those (51 of 141 validation
windows with both limbs dropping out have none), and the guard fired on 18 % of in-content
dropout windows, against 2 % with this rule (docs/log/round-14.md).  A reference records the rule
it was computed under, and a take is judged by the same one (a reference without one: round 10's).
The reference: its quantiles on the model's own validation windows
(each with the same mask, so the frames scored are alike).  A take below the reference's
``quantile`` keeps its start; the quantile was chosen on one left-out content (the Bandai-2
"elderly" style, `experiments/out_of_content.py`) and checked on another ("run").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import GraphMoGlowError

#: the reference quantiles a checkpoint keeps (the guard's threshold is one of them)
QUANTILES = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5)


#: which frames `typicality` scores: those observed themselves (round 14, the default), or
#: those observed with their whole history (round 10; references saved without a rule used it)
SCORED = ("observed", "history")


def typicality(model: Any, clips: np.ndarray, hidden: np.ndarray, batch: int = 64,
               scored: str = "observed") -> np.ndarray:
    """(N,) the flow's mean log-likelihood (nats per pose coordinate) of each take's frames t >= H
    that `scored` names (`SCORED`); NaN for a take with no such frame.  `clips` (N, T, D) is the
    take with its hidden entries filled by the start (they reach the scored frames through the
    history and the couplings' recurrent state, so they must be plausible values, not zeros)."""
    import torch

    if scored not in SCORED:
        raise GraphMoGlowError(f"unknown typicality rule {scored!r} (known: {', '.join(SCORED)})")
    h = model.history
    n, t_len, _ = clips.shape
    seen = ~np.asarray(hidden, dtype=bool).any(axis=-1)  # (N, T) frames with nothing hidden
    if t_len <= h:
        return np.full(n, np.nan)
    first = h if scored == "history" else 0  # frame t is judged when frames t-first..t are observed
    run = np.stack([seen[:, t - first : t + 1].all(axis=1) for t in range(h, t_len)], axis=1)  # (N, T - H)
    total = np.zeros(n)
    dev, dt = model.mean.device, model.mean.dtype
    if not np.isfinite(clips).all():
        raise GraphMoGlowError("typicality needs a complete take (hidden entries filled)")
    with torch.no_grad():
        for b0 in range(0, n, batch):
            x = torch.as_tensor(clips[b0 : b0 + batch], device=dev, dtype=dt)
            logp = model.log_prob(x).double().cpu().numpy()
            total[b0 : b0 + batch] = (logp * run[b0 : b0 + batch]).sum(axis=1)
    count = run.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1) / model.pose_dim, np.nan)


def guard_reference(model: Any, windows: np.ndarray, hidden: np.ndarray, scored: str = "observed") -> dict:
    """The reference a checkpoint keeps: quantiles of `typicality` (rule `scored`, recorded in it) on
    validation `windows` under `hidden` (the masks of the settings it was chosen on)."""
    tau = typicality(model, windows, hidden, scored=scored)
    tau = tau[np.isfinite(tau)]
    if not len(tau):
        raise GraphMoGlowError("guard reference: no validation window has a frame its rule scores")
    return {"quantiles": {f"{q:g}": float(np.quantile(tau, q)) for q in QUANTILES}, "n_windows": int(len(tau)),
            "scored": scored}


def reference_rule(reference: dict) -> str:
    """The typicality rule a reference was computed under (saved before round 14: "history")."""
    return reference.get("scored", "history")


#: the masks a reference is computed under: the paper protocol (hidden in the first H frames) for
#: each of these marker sets, pooled (`masks.protocol_mask`, seed 1)
REFERENCE_SETTINGS = ("right_arm", "left_leg", "right_arm+left_leg", "random4")


def validation_reference(model: Any, windows: np.ndarray, skeleton: Any, fps: float, start_filler: Any,
                         scored: str = "observed") -> dict:
    """`guard_reference` on validation `windows` (N, T, D) under `REFERENCE_SETTINGS`' paper-protocol
    masks, each take filled by `start_filler` (the fill `map` starts from) -- what shipping stores
    and `experiments/choose_guard.py` judges by."""
    from ..masks import protocol_mask

    n, t_len, _ = windows.shape
    masks = [protocol_mask(s, skeleton, n, t_len, model.history, "paper", fps, 1) for s in REFERENCE_SETTINGS]
    filled = np.concatenate([start_filler.fill(windows, h) for h in masks])
    return guard_reference(model, filled, np.concatenate(masks), scored)


def guard_fires(tau: np.ndarray, reference: dict, quantile: float) -> np.ndarray:
    """(N,) bool: the takes whose typicality lies below the reference's `quantile`, and those with
    nothing to judge by (NaN: no frame the rule scores, as in a take whose every frame after the
    first H has a hidden marker): where the model cannot tell whether it knows a take, its
    density does not overrule the start (round 10's rule let them through: on CMU takes of 23 and
    28 frames `map` then lost to its start in 3 of 4 fills, docs/log/round-11.md)."""
    key = f"{quantile:g}"
    if key not in reference.get("quantiles", {}):
        raise GraphMoGlowError(f"the guard reference has no quantile {key} (it has {', '.join(reference['quantiles'])})")
    return np.nan_to_num(np.asarray(tau, dtype=np.float64), nan=-np.inf) < reference["quantiles"][key]


def apply_guard(model: Any, hidden: np.ndarray, filled: np.ndarray, start: np.ndarray,
                reference: dict, quantile: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`filled` with the takes the guard fires on set back to `start` (hidden entries only), the
    (N,) bool of those takes and their (N,) typicality (judged on the take as `start` fills it)."""
    from .sequential import _poses

    tau = typicality(model, start, hidden, scored=reference_rule(reference))
    fires = guard_fires(tau, reference, quantile)
    out = filled.copy()
    mask = hidden & fires[:, None, None]
    _poses(out)[mask] = _poses(start)[mask]
    return out, fires, tau


def guard_map_fill(model: Any, info: dict, map_cfg: Any, hidden: np.ndarray, filled: np.ndarray,
                   start: np.ndarray | None) -> tuple[np.ndarray, dict]:
    """``reconstruct``'s default guard on a `map` fill: `apply_guard` at `map_cfg.guard` (None:
    `chosen.GUARD_QUANTILE`) with the reference the checkpoint's `info` carries, where it carries one
    and `map` had a start.  The (possibly) guarded fill and what the guard did (for the header)."""
    from .chosen import GUARD_QUANTILE

    q = GUARD_QUANTILE if map_cfg.guard is None else map_cfg.guard
    reference = info.get("ood_guard")
    if not q or reference is None or start is None:
        why = "off" if not q else ("the checkpoint carries no reference" if reference is None else "no start")
        return filled, {"applied": False, "why": why}
    out, fires, tau = apply_guard(model, hidden, filled, start, reference, q)
    return out, {"applied": True, "quantile": q, "threshold": reference["quantiles"][f"{q:g}"],
                 "scored": reference_rule(reference),
                 "fired": int(fires.sum()), "takes": int(len(fires)), "unjudged": int((~np.isfinite(tau)).sum()),
                 "typicality": [None if not np.isfinite(v) else round(float(v), 4) for v in tau[:100]]}
