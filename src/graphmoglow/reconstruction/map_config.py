"""`map`'s settings (`MapConfig`), what a run reports (`MapReport`), and the settings chosen on
validation for a model (`chosen_map_config`).

Where it sits: read by `map_optimise.map_impute` and `map_objective`; the job
(`reconstruction.job`) builds one from `chosen.chosen_settings` with ``--map-set`` on top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from ..errors import GraphMoGlowError
from .chosen import MAP_MIRROR, STYLE_GATE, chosen_settings

DIRECTIONS = ("forward", "both")
OBJECTIVES = ("joint", "local")
ANCHOR_METRICS = ("euclidean", "gaussian", "joint")
MIRRORS = ("off", "edges", "all")
#: which of the picked style experts fill (`MapConfig.style_gate`)
STYLE_GATES = ("off", "typicality")
#: `MapConfig` fields that say how to run, not what was chosen (never in a checkpoint's map_settings)
RUN_FIELDS = ("bf16", "progress", "batch_size")


@dataclass
class MapConfig:
    """Settings of `map_impute` (``reconstruct --map-set key=value`` names these fields).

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
            most where a gap is pinned on both sides (docs/log/round-5.md).
        bone: weight (nats per cm^2) of the squared bone-length deviations.
        min_gap: interior hidden runs of a marker (observed on both sides) shorter than this
            many frames keep their start: on short gaps an interpolation from both sides beats
            what the likelihood moves it to (docs/log/round-4.md); 0 = none.
        tol: early stop when no take's objective improved by more than `tol` nats per hidden
            entry over the last `patience` iterations; 0 = run every step.
        patience: see `tol`.
        min_steps: the early stop is not checked before this many iterations (under the
            gaussian and joint anchors the first Adam steps lower the objective, which an
            early stop would take for convergence).
        batch_size: takes optimised together.
        workers: batches optimised side by side, one thread each (the takes split evenly over
            them, at most `batch_size` a batch; forked processes on the CPU where the OS forks,
            else threads); on a 2-core CPU 2 beats one batch on 2 threads, whose kernels are too
            small to share (benchmarks/bench_map.py).  A job of a few takes runs each batch's two
            time directions side by side instead (`map_optimise.directions_side_by_side`).
        bf16: bfloat16 autocast in the model's LSTMs / graph convolutions.
        progress: a tqdm bar over batches.
        guard: the out-of-content guard's quantile (`guard.py`): a take the model finds less
            familiar than this share of its validation windows keeps its start; None =
            `chosen.GUARD_QUANTILE`, 0 = off.  `map_impute` does not read it: the job applies the
            guard, with the reference the checkpoint carries (``ood_guard``).
        reverse_model: a checkpoint (path or shipped name) whose flow scores the reversed take
            in place of the model (a run of ``train --set direction=reversed``); "" = the model.
        expert: a checkpoint whose flow joins the model's in both directions, a product of
            experts (`density.MapDensity`): (1 - `expert_weight`) x the model's log-likelihood +
            `expert_weight` x the expert's; "" = none.  Like `guard`, read by the job
            (`density.density_for`), not by `map_impute`.
        expert_weight: see `expert`, in (0, 1).
        style_experts: where the checkpoint carries style experts (`experts.py`) and `map`
            starts from its style mixture, fill each take with the expert of the style the
            mixture picks for it (False: the model alone).  Read by the engine, not `map_impute`.
        style_gate: which picked experts fill (`experts.gate_styles`): "off" (every one) or
            "typicality" (only where the expert finds the take's observed motion more likely than
            the model does, by more than `style_gate_margin` nats per pose coordinate).
            `chosen_map_config` sets it to `chosen.STYLE_GATE` where the chosen settings do not name it.
        style_gate_margin: see `style_gate`.
        mirror: which takes (each far-apart gap cluster a take of its own) are filled together
            with their lateral mirror image, the two fills averaged (`mirror.mirror_average`;
            twice their work): "off", "edges" (a cluster with a hidden run at the take's first
            or last frame, where only one side pins the fill) or "all".  `chosen_map_config`
            sets it to `chosen.MAP_MIRROR` where the chosen settings do not name it.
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
    guard: float | None = None
    reverse_model: str = ""
    expert: str = ""
    expert_weight: float = 0.5
    mirror: str = "off"
    style_experts: bool = True
    style_gate: str = "off"
    style_gate_margin: float = 0.0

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
        if not 0 < self.expert_weight < 1:
            raise GraphMoGlowError(f"map expert_weight is in (0, 1), got {self.expert_weight}")
        if self.mirror not in MIRRORS:
            raise GraphMoGlowError(f"map mirror must be one of {', '.join(MIRRORS)}, got {self.mirror!r}")
        if self.style_gate not in STYLE_GATES:
            raise GraphMoGlowError(f"map style_gate must be one of {', '.join(STYLE_GATES)}, got {self.style_gate!r}")
        if not math.isfinite(self.style_gate_margin):
            raise GraphMoGlowError(f"map style_gate_margin must be finite, got {self.style_gate_margin}")
        if self.guard is not None and not 0 <= self.guard < 1:
            raise GraphMoGlowError(f"map guard is a quantile in [0, 1), got {self.guard}")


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
    #: whether the batches ran in bf16 (asked for, and batches of at least `BF16_MIN_BATCH` takes)
    bf16: bool = False


def chosen_map_config(model_or_kind: Any, info: Mapping[str, Any] | None = None, **overrides) -> MapConfig:
    """The `MapConfig` chosen on validation for a model kind or a loaded model (with its
    checkpoint's `info`: its own ``map_settings`` win; `chosen.chosen_settings`), with
    `overrides` that are not None on top.  Settings a checkpoint carries that are not usable
    raise `GraphMoGlowError` naming the checkpoint."""
    settings = chosen_settings(model_or_kind, info)
    if (info or {}).get("map_settings") is not None:
        check_map_settings(settings, f"{info.get('path', 'checkpoint')}: checkpoint's map_settings")
    settings.setdefault("mirror", MAP_MIRROR)
    settings.setdefault("style_gate", STYLE_GATE)
    return MapConfig(**{**settings, **{k: v for k, v in overrides.items() if v is not None}})


def check_map_settings(settings: Mapping[str, Any], where: str = "map_settings") -> None:
    """`settings` are `MapConfig` fields chosen on validation (not how to run: `RUN_FIELDS`) with
    usable values; else `GraphMoGlowError` starting with `where`."""
    if not isinstance(settings, Mapping):
        raise GraphMoGlowError(f"{where} must be a dict of MapConfig fields")
    if set(RUN_FIELDS) & set(settings):
        raise GraphMoGlowError(f"{where} hold what was chosen on validation, not bf16 / progress / batch_size")
    try:
        MapConfig(**settings).validate()
    except (GraphMoGlowError, TypeError, ValueError) as e:
        raise GraphMoGlowError(f"{where} are not usable: {' '.join(str(e).split())}") from None


def map_field_names() -> tuple[str, ...]:
    """The `MapConfig` fields (what ``--map-set`` may name)."""
    return tuple(f.name for f in fields(MapConfig))
