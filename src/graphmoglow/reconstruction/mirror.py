"""`map`'s mirror average: a take and its lateral mirror image are filled together, and the two
fills (the second mirrored back) are averaged.

Why: the flow is trained on mirrored clips too (`batches.augment`), so the mirror image of a take
is as much in its distribution as the take itself -- yet the trained flow is not exactly
mirror-symmetric, and neither is the joint Gaussian that starts `map`.  The two fills err
differently, and their mean errs less than either (round 18, validation: 4.9-7.5 % on every
paper-protocol cell; docs/log/round-18.md).  Mirroring is exact (`features.mirror`: joints
swapped, x and the lateral controls negated) and an involution, so the observed entries and the
controls come back bit-identical; only the hidden entries are averaged.

Where it sits: `map_optimise.map_impute` calls `mirror_average` for the takes `MapConfig.mirror`
picks (`mirrored_takes`; after far-apart gap clusters became takes of their own); it stacks their
mirror images under the takes and calls `map_impute` once on them all (batches, workers and both
time directions as usual), with the start mirrored and its precision renamed to the mirrored
coordinates (`mirror_precision`).  Chosen: ``edges`` (`chosen.MAP_MIRROR`): gaps inside a take,
pinned on both sides, gained under 3 % on validation, at twice the work.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..features import mirror
from .baselines.precision import FramePrecision, TakePrecision
from .map_config import MapConfig, MapReport


def _coordinate_map(m: int, perm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the 3M pose coordinates of a mirrored frame: the original coordinate each one holds,
    and its sign (x negated)."""
    index = (3 * np.asarray(perm)[:, None] + np.arange(3)).reshape(-1)
    sign = np.tile([-1.0, 1.0, 1.0], m)
    return index, sign


def mirror_precision(precision: Any, hidden: np.ndarray, perm: list[int] | np.ndarray) -> Any:
    """The precision of a start's hidden entries (`hidden` (N, T, M), the take's mask) renamed
    for the mirrored take (joints permuted by `perm`, x negated): the same Gaussian in the
    mirrored coordinates.  A `TakePrecision` or a `FramePrecision`; None stays None."""
    if precision is None:
        return None
    index, sign = _coordinate_map(hidden.shape[-1], perm)
    if isinstance(precision, FramePrecision):
        blocks = sign[:, None] * precision.blocks[:, index][:, :, index] * sign[None, :]
        return FramePrecision(precision.group.copy(), blocks)
    out = []
    for q, take in zip(precision.matrices, hidden):
        frames = np.arange(len(take))[:, None] * len(index)
        index_t, sign_t = (index + frames).reshape(-1), np.tile(sign, len(take))  # over the take's coordinates
        entries = np.repeat(take, 3, axis=-1).reshape(-1)  # hidden coordinates, in the order of q's rows
        order = np.full(entries.shape, -1)
        order[entries] = np.arange(int(entries.sum()))
        mirrored = entries[index_t]
        pick, d = order[index_t][mirrored], sp.diags(sign_t[mirrored])
        out.append((d @ q[pick][:, pick] @ d).tocsr())
    return TakePrecision(out)


def _stack_precision(precision: Any, mirrored: Any) -> Any:
    if precision is None:
        return None
    if isinstance(precision, FramePrecision):
        group = np.where(mirrored.group >= 0, mirrored.group + len(precision.blocks), -1)
        return FramePrecision(np.concatenate([precision.group, group]),
                              np.concatenate([precision.blocks, mirrored.blocks]))
    return TakePrecision(list(precision.matrices) + list(mirrored.matrices))


def mirrored_takes(hidden: np.ndarray, mirror_setting: str) -> np.ndarray:
    """(N,) bool: the takes `MapConfig.mirror` (``off`` / ``edges`` / ``all``) fills with their
    mirror image -- for ``edges``, those with a hidden run at their first or last frame."""
    if mirror_setting == "off" or not hidden.size:
        return np.zeros(len(hidden), dtype=bool)
    if mirror_setting == "all":
        return hidden.reshape(len(hidden), -1).any(axis=1)
    return (hidden[:, 0] | hidden[:, -1]).any(axis=-1)


def mirror_average(impute: Any, model: Any, clips: np.ndarray, hidden: np.ndarray, start: np.ndarray,
                   cfg: MapConfig, which: np.ndarray, record: tuple[int, ...] = (), start_precision: Any = None
                   ) -> tuple[np.ndarray, MapReport]:
    """`impute` (`map_optimise.map_impute`) of the N takes and the mirror images of those in
    `which` ((N,) bool) in one call; a hidden entry of a take in `which` is the mean of its two
    fills.  The report's objectives are, for those takes, the two fills' mean (nats); its
    iterations and traces those of every batch of the call."""
    skeleton = model.skeleton
    perm = skeleton.mirror_permutation()
    n, m = len(clips), hidden.shape[-1]
    rows = np.flatnonzero(which)
    both = np.concatenate([clips, mirror(clips[rows], skeleton)])
    both_hidden = np.concatenate([hidden, hidden[rows][..., perm]])
    both_start = np.concatenate([start, mirror(start[rows], skeleton)])
    own = None if start_precision is None else start_precision.takes(rows)
    both_precision = _stack_precision(start_precision, mirror_precision(own, hidden[rows], perm))
    filled, report = impute(model, both, both_hidden, both_start, replace(cfg, mirror="off"), record,
                            both_precision)

    def average(result: np.ndarray) -> np.ndarray:
        out = np.array(result[:n], copy=True)
        mean = 0.5 * (result[rows, :, : 3 * m] + mirror(result[n:], skeleton)[..., : 3 * m])
        pose = out[rows, :, : 3 * m].reshape(len(rows), -1, m, 3)
        pose[hidden[rows]] = mean.reshape(len(rows), -1, m, 3)[hidden[rows]]
        out[rows, :, : 3 * m] = pose.reshape(len(rows), -1, 3 * m)
        return out

    start_obj, final_obj = report.start_objective[:n].copy(), report.final_objective[:n].copy()
    start_obj[rows] = 0.5 * (start_obj[rows] + report.start_objective[n:])
    final_obj[rows] = 0.5 * (final_obj[rows] + report.final_objective[n:])
    merged = MapReport(start_obj, final_obj, report.iterations, report.traces,
                       {k: average(v) for k, v in report.snapshots.items()}, report.bf16)
    return average(filled), merged

