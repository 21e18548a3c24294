"""Training configuration: `TrainConfig`, the training presets, config files and ``--set``.

Where it sits: `train` runs what `resolve_config` returns; every checkpoint carries both
configs (`graphmoglow.checkpoint`), so a run describes itself.  Precedence, later wins:
preset, then a JSON/TOML config file, then each ``--set key=value``, then ``--steps`` /
``--seed``.  A bare key goes to whichever config has it; "steps" is ambiguous, so a bare
``steps`` means optimiser steps and the flow depth K is ``model.flow_steps`` (or bare
``flow_steps``).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Optional

from .errors import GraphMoGlowError, InputFileError
from .models import MODELS, ModelConfig
from .precision import PRECISIONS

#: learning-rate schedules (`TrainConfig.schedule`)
SCHEDULES = ("noam", "cosine")
#: which time direction a run models (`TrainConfig.direction`)
DIRECTIONS = ("both", "reversed")


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping of one run (saved in every checkpoint).

    Arguments:
        preset: name of the preset it started from.
        steps: total optimiser steps.
        batch_size: windows per global batch (split over DDP ranks).
        lr: Adam's base learning rate.
        warmup: Noam warm-up steps.
        lr_floor: lowest learning rate after warm-up.
        clip_value: gradient clipping by value (0 = off).
        clip_norm: gradient clipping by global norm (0 = off).
        mirror: lateral mirroring augmentation (p = 0.5 per window).
        reverse: time-reversal augmentation (p = 0.5 per window).
        direction: "both" (each window time-reversed with p = 0.5 when `reverse`: one model of
            both directions, what `map`'s two likelihood terms share by default) or "reversed"
            (every training and validation window time-reversed: a model of the reversed
            motion alone, for `map`'s reversed term).
        init: a checkpoint whose weights start the run ("" = a fresh initialisation); its
            model config must be the run's, but for the dropouts (`train.TRAINING_ONLY_KEYS`).
            The optimiser, schedule and steps start afresh.
        eval_every: steps between validation passes.
        ckpt_every: steps between checkpoints (RUN/last.pt).
        log_every: steps between CSV rows.
        val_windows: at most this many validation windows (evenly spaced), 0 = all.
        seed: seed of the initialisation, data order, augmentation and dropout.
        noise_cm: std (cm) of Gaussian noise added to the training poses (0 = off).  The
            pose has exactly constant channels (the hips' x and z in the root frame are 0
            by definition of the root), so its density is singular; without noise the
            graph-layout flows (SMG, STMG), whose 3x3 mixing keeps the hips' degenerate
            channels inside one node, diverge within two optimiser steps (NLL 1e10 at
            step 2 on the Bandai set).  0.01 cm is far below capture noise and bounds the
            density; validation and test data are never noised.
        schedule: "noam" (MoGlow's warm-up then 1/sqrt decay, floored at `lr_floor`) or
            "cosine" (warm-up, then a half cosine from `lr` down to `lr_floor` at `steps`:
            a schedule sized to the run's length).
        time_budget_min: wall-clock budget in minutes (0 = none); the run stops at the
            budget (or at `steps`, whichever comes first) with a final validation and
            checkpoint.  Under a step-sized schedule ("cosine") the run first times its
            first steps and sets `steps` to what fits in the budget, so the schedule ends
            with the budget; that length is stored and `--resume` keeps it.
        window: frames per training window (0 = the prepared folder's window).  Windows are
            cut lazily from the split's full clips with the folder's overlap, so a shorter
            window also trains on clips too short for the folder's; validation keeps the
            folder's windows, so the NLL stays comparable between runs.
        final_window: frames per training window in the last `final_frac` of the steps
            (0 = off).  The batch shrinks to keep the frames per step (batch_size * window /
            final_window windows), so a step costs about the same.  The short windows of the
            main phase are fast, but a recurrent coupling never sees a state older than
            `window` frames; the final phase trains it on the generation lengths it meets.
        final_frac: the share of the steps trained at `final_window`.
        precision: "auto" (bf16 where the device runs it natively, else fp32), "fp32" or
            "bf16" (`graphmoglow.precision`); a checkpoint stores what actually ran.
        time_scale: speed augmentation (0 = off): with p = 0.5 a window is resampled from its
            clip at a speed s drawn uniformly from [1 - time_scale, 1 + time_scale] (s source
            frames per frame; poses interpolated linearly, the root's per-frame controls times
            s), so the flow sees each gait at nearby speeds (round 27).
        exclude: leave out of training and validation the clips whose name contains this
            text ("" = none): the out-of-content study trains without a style, then fills it.
            The normalisation statistics stay the prepared folder's.
    """

    preset: str = "paper"
    steps: int = 80_000
    batch_size: int = 100
    lr: float = 1e-3
    warmup: int = 1000
    lr_floor: float = 1e-4
    clip_value: float = 5.0
    clip_norm: float = 100.0
    mirror: bool = True
    reverse: bool = True
    direction: str = "both"
    init: str = ""
    eval_every: int = 1000
    ckpt_every: int = 500
    log_every: int = 10
    val_windows: int = 2000
    seed: int = 0
    noise_cm: float = 0.01
    schedule: str = "noam"
    time_budget_min: float = 0.0
    window: int = 0
    final_window: int = 0
    final_frac: float = 0.25
    precision: str = "auto"
    time_scale: float = 0.0
    exclude: str = ""


#: preset -> (model overrides, train overrides).  ``paper``: the paper's / MoGlow's values
#: (history dropout 0.95 = MoGlow's locomotion configuration).  ``cpu``: see docs below.
TRAINING_PRESETS: dict[str, tuple[dict, dict]] = {
    "paper": ({}, {}),
    # cpu: the best a model reached in 30 minutes on one thread of the shared 2-core machine
    # (docs/RESULTS.md, round 3's study on the validation split): round 2's architecture
    # (sized from benchmarks/bench_train.py: batch 32, K = 8, one ST-GCN block) with
    # 40-frame training windows (twice the steps per minute, and the clips too short for 80
    # frames), a cosine schedule sized to the budget, history dropout 0.3 (0.5 / 0.7 / 0.95
    # were worse at every step count; 0, round 16: a far better NLL, but `map` fills worse when
    # trained from scratch, docs/log/round-16.md; 0.6 / 0.9 before a fine-tune at 0, round 19:
    # the right arm's fill no better, docs/log/round-19.md) and time reversal on (off was better for
    # generation, but the reverse pass of reconstruction needs it).
    "cpu": (
        {"flow_steps": 8, "hidden": 128, "gcn_features": 8, "stgcn_features": 8, "stgcn_layers": 1,
         "history_dropout": 0.3},
        {"steps": 100_000, "time_budget_min": 30.0, "schedule": "cosine", "window": 40, "batch_size": 32,
         "warmup": 100, "eval_every": 250, "ckpt_every": 50, "log_every": 10, "val_windows": 256},
    ),
    # long: the cpu recipe for a 115-minute budget (<= 2 h on one thread).  Round 3 measured
    # the cpu recipe at 30 minutes beating round 2's recipe at 98 (val NLL -1.10 vs -0.66
    # for STMG, footsteps closer to the real motion); this length of it is not yet measured.
    # The shipped models are round 2's recipe (80-frame windows, Noam): `--set window=0
    # --set schedule=noam` with this preset retrains them.
    "long": (
        {"flow_steps": 8, "hidden": 128, "gcn_features": 8, "stgcn_features": 8, "stgcn_layers": 1,
         "history_dropout": 0.3},
        {"steps": 100_000, "time_budget_min": 115.0, "schedule": "cosine", "window": 40, "batch_size": 32,
         "warmup": 100, "eval_every": 250, "ckpt_every": 50, "log_every": 10, "val_windows": 256},
    ),
    "tiny": (
        {"flow_steps": 2, "hidden": 8, "gcn_features": 3, "gcn_layers": 1, "stgcn_features": 3,
         "stgcn_layers": 1, "history_dropout": 0.5},
        {"steps": 6, "batch_size": 4, "warmup": 2, "eval_every": 3, "ckpt_every": 3,
         "log_every": 1, "val_windows": 8},
    ),
}


# -- configuration ----------------------------------------------------------------------
def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _apply(model_cfg: ModelConfig, train_cfg: TrainConfig, key: str, value: Any, where: str):
    mk = {f.name for f in fields(ModelConfig)}
    tk = {f.name for f in fields(TrainConfig)}
    section, _, name = key.rpartition(".")
    if section not in ("", "model", "train"):
        raise GraphMoGlowError(f"{where}: unknown section {section!r} in {key!r} (use model. or train.)")
    if section == "model" or (section == "" and name in mk and name not in tk):
        if name not in mk:
            raise GraphMoGlowError(f"{where}: unknown model setting {name!r}")
        return replace(model_cfg, **{name: value}), train_cfg
    if name not in tk:
        raise GraphMoGlowError(f"{where}: unknown setting {key!r}")
    return model_cfg, replace(train_cfg, **{name: value})


def _read_config_file(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as e:
        raise InputFileError(path, f"cannot read config: {e.strerror or e}") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        line = getattr(e, "lineno", None)
        raise InputFileError(path, f"malformed config: {e}", line) from None
    if not isinstance(data, dict):
        raise InputFileError(path, "config must be a table/object")
    flat: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("model", "train") and isinstance(v, dict):
            flat.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            flat[k] = v
    return flat


def resolve_config(model: str, preset: str, config_file: Optional[str] = None,
                   sets: Optional[list[str]] = None, steps: Optional[int] = None,
                   seed: Optional[int] = None) -> tuple[ModelConfig, TrainConfig]:
    """Preset, then config file, then --set, then --steps / --seed (later wins)."""
    if preset not in TRAINING_PRESETS:
        raise GraphMoGlowError(f"unknown preset {preset!r}; choose one of {', '.join(TRAINING_PRESETS)}")
    if model not in MODELS:
        raise GraphMoGlowError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
    m_over, t_over = TRAINING_PRESETS[preset]
    mc = replace(ModelConfig(model=model), **m_over)
    tc = replace(TrainConfig(preset=preset), **t_over)
    if config_file:
        for k, v in _read_config_file(Path(config_file)).items():
            mc, tc = _apply(mc, tc, k, v, config_file)
    for item in sets or []:
        if "=" not in item:
            raise GraphMoGlowError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        mc, tc = _apply(mc, tc, k.strip(), _parse_value(v.strip()), "--set")
    if steps is not None:
        tc = replace(tc, steps=steps)
    if seed is not None:
        tc = replace(tc, seed=seed)
    if mc.model != model:
        raise GraphMoGlowError(f"the config sets model={mc.model!r} but --model is {model!r}")
    mc.validate()
    if tc.batch_size < 1 or tc.steps < 0:
        raise GraphMoGlowError("batch_size must be >= 1 and steps >= 0")
    if tc.schedule not in SCHEDULES:
        raise GraphMoGlowError(f"unknown schedule {tc.schedule!r}; choose one of {', '.join(SCHEDULES)}")
    if tc.direction not in DIRECTIONS:
        raise GraphMoGlowError(f"unknown direction {tc.direction!r}; choose one of {', '.join(DIRECTIONS)}")
    if tc.precision not in PRECISIONS:
        raise GraphMoGlowError(f"unknown precision {tc.precision!r}; choose one of {', '.join(PRECISIONS)}")
    if tc.time_budget_min < 0:
        raise GraphMoGlowError("time_budget_min must be >= 0")
    if tc.window < 0 or (tc.window and tc.window <= mc.history):
        raise GraphMoGlowError(f"window must be 0 (the data's) or more than history={mc.history} frames, got {tc.window}")
    if tc.final_window < 0 or (tc.final_window and tc.final_window <= mc.history) or not 0 < tc.final_frac <= 1:
        raise GraphMoGlowError(f"final_window must be 0 (off) or more than history={mc.history} frames, and "
                               f"final_frac in (0, 1]; got {tc.final_window}, {tc.final_frac}")
    if not 0 <= tc.time_scale < 1:
        raise GraphMoGlowError(f"time_scale must be in [0, 1) (0 = off), got {tc.time_scale}")
    return mc, tc
