"""Missing-marker reconstruction by forward and time-reversed generation (paper Sec. III-C).

Where it sits: uses a trained flow (the model API in docs/FORMATS.md), the missing-marker
settings of `graphmoglow.masks` and the sequence files of `graphmoglow.io.sequence`; scored by
`graphmoglow.metrics.reconstruction`.  One file per idea:

* `engine` -- `reconstruct`, the engine (arrays in, arrays out, on the model's device and in its dtype);
* `sequential` -- the ``fill`` and ``paper`` procedures;
* `map_config`, `map_objective`, `map_optimise` -- ``map``: its settings, its objective, its Adam loop;
* `experts` -- style experts: ``map`` fills each take with the flow of the style its start picks;
* `starts` -- one rule for fitting a baseline (``map``'s start, `reproduce`, the experiments);
* `chosen` -- the values chosen on validation, one provenance line each (`chosen_settings`);
* `baselines/` -- the non-learned fillers, one file per family, precisions returned as values;
* `job` -- `ReconstructConfig` + `reconstruct_file` and ``graphmoglow reconstruct``.

Missing markers are ``hidden`` (N, T, M) bool arrays, True = missing.

Three procedures (``--procedure``):

* ``paper`` -- the paper's: the model sees the masked first H frames (the past), *generates*
  every later frame from them under the input's controls, then the generated sequence and
  its controls are reversed in time (`features.reverse`, with the one-frame control shift)
  and the model, conditioned on the reversed generated frames, generates the frames of the
  past; their values fill the holes of the first H frames.  Holes after frame H are filled
  from the forward generation.
* ``fill`` (default; a generalisation for holes anywhere in a take) -- a forward pass runs
  through the *observed* sequence: every frame t >= H is conditioned on the H frames before it
  (observed values, plus values already filled, all marked observed; hidden ones masked as
  the model's ``mask_fill`` says) and, where frame t has missing markers, a pose is sampled and
  only its missing markers are kept.  The recurrent state is then advanced with the merged
  frame (``log_prob_step``), so later frames are conditioned on what is really there.  A
  reverse pass does the same on the reversed sequence and fills what is left: the holes in the
  first H frames, which nothing precedes.
* ``map`` -- the missing entries that maximise the flow's exact log-likelihood of the whole
  take (forward and time-reversed), every observed entry fixed (`map_optimise`),
  started from a cheap fill: a baseline fitted on a prepared folder's training split (the CLI's
  default, the joint spatio-temporal Gaussian: ``--data DIR``), or the ``fill`` procedure
  (``--map-start fill``; also what `reconstruct` uses when given no start).

Improvement over one sample (``--samples N --combine best|mean``): N candidate poses per
frame; ``best`` keeps the candidate whose *observed* markers of the same frame agree best
with the observation (squared cm), ``mean`` (the default, 8 candidates) averages the
candidates' missing markers.  The N candidates run the conditioning network N times on the
same history (the model API samples from a history, not from a computed conditioning).

Guarantees: observed values and the controls come back bit-identical (the output is a copy of
the input with only the missing entries replaced) and the output has the input's shape.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the module of this package that defines it (imported on first use, so that
#: ``graphmoglow reconstruct --help`` and the numpy-only baselines do not import torch)
_HOMES = {
    "reconstruct": "engine", "PROCEDURES": "engine", "COMBINE": "engine",
    "sequential_fill": "sequential",
    "MapConfig": "map_config", "MapReport": "map_config", "chosen_map_config": "map_config",
    "DIRECTIONS": "map_config", "OBJECTIVES": "map_config", "ANCHOR_METRICS": "map_config",
    "map_impute": "map_optimise",
    "chosen_settings": "chosen", "MAP_SETTINGS": "chosen", "MAP_START": "chosen", "JOINT_START": "chosen", "BASELINE_PARAMS": "chosen",
    "fit_baseline": "starts", "baseline_start": "starts", "fill_start": "starts", "parse_start": "starts",
    "baseline_from_arrays": "starts",
    "BASELINES": "baselines", "make_filler": "baselines", "FramePrecision": "baselines", "TakePrecision": "baselines",
    "ReconstructConfig": "job", "reconstruct_file": "job",
    "StyleExperts": "experts", "pack_experts": "experts",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
