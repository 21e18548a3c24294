"""The values chosen on validation, in one place, each with one provenance line (script, split,
date), read through one function, `chosen_settings`.

Where it sits: a leaf (numpy-free, torch-free): `map_config.MapConfig` takes `chosen_settings`'
dict, `starts` takes `MAP_START`, the baselines take `BASELINE_PARAMS`.  A checkpoint may
carry its own ``map_settings`` (`checkpoint.export_weights`): they travel in the checkpoint's
``info`` and win over the kind's.  How each value was chosen, with its tables:
docs/log/ (the round named) and experiments/README.md.
"""

from __future__ import annotations

from typing import Any, Mapping

#: `map` per model kind (`MapConfig` fields; the others take `MapConfig`'s defaults).
MAP_SETTINGS: dict[str, dict] = {
    # experiments/choose_map.py, Bandai val, 2026-12-15 (rounds 6-7): 250 steps; joint objective inside gaps
    "mg": {"steps": 250, "objective": "local", "interior_objective": "joint", "anchor": 3.0, "anchor_metric": "joint",
           "interior_anchor": 10.0, "bone": 10.0, "min_gap": 0, "tol": 0.0},
    # experiments/choose_map.py, Bandai val, 2026-12-15 (rounds 4-7): SMG not chosen; 0 steps, map returns its start
    "smg": {"steps": 0},
    # experiments/choose_map.py, Bandai val, 2026-12-15 (round 7): 100 steps, local everywhere
    "stmg": {"steps": 100, "objective": "local", "anchor": 3.0, "anchor_metric": "joint", "interior_anchor": 10.0,
             "bone": 10.0, "min_gap": 0, "tol": 0.0},
}

#: Which takes `map` fills together with their mirror image, the two fills averaged (`MapConfig.mirror`),
#: for every model whose chosen settings do not say.
# experiments/fill_ensemble.py, Bandai val, 2026-12-24 (round 18): the shipped MG's paper protocol (gaps at a
# take's edge) 4.9-7.5 % better in all four cells; 1-s gaps inside the take 0.9-3.2 % (under the 3 % bar): "edges"
MAP_MIRROR = "edges"

#: Which picked style experts fill (`MapConfig.style_gate`, `experts.gate_styles`), for every model whose
#: chosen settings do not say: "typicality", only where the expert finds the take likelier than the model.
# experiments/expert_gate.py, Bandai val, 2026-12-25 (round 26), 0.5- and 1-s gaps, 47 windows x 8 settings: at
# margin 0 every take of the mixture's pick passed (its expert's typicality 0.000-0.010 to 0.14 median nats above
# the model's) and no take of a wrong pick did (0.49 nats or more below): the right pick's fills unchanged, a
# wrong pick's 1.16-1.29 x the shipped MG -> 1.000 x
STYLE_GATE = "typicality"

#: Baseline parameters (one setting for every gap).
BASELINE_PARAMS: dict[str, dict] = {
    # experiments/choose_baselines.py, Bandai val, 2026-12-14 (round 2)
    "st_gaussian": {"half_width": 8, "ridge_cm2": 1e-4},
    # the narrowest window within 3 % of the best mean (h 12 / 16 / 20 / 24 / 28: 1 / 0.972 / 0.949 / 0.935 / 0.928 x
    # round 6's h 12, which was the edge of its grid 4-12); the ridge is round 6's
    # controls (round 22, experiments/gaussian_controls.py): conditioned on the root's controls too, 0.874-0.994 x
    # without them in all 16 settings (mean 0.948; the left leg's 1-s gaps 0.879)
    # experiments/choose_joint_gaussian.py, Bandai val, 2026-12-24 (round 21, --within 0.03; round 6: 2026-12-15)
    "joint_gaussian": {"half_width": 20, "ridge_cm2": 1e-4, "controls": True},
    # groups: round 6's joint Gaussian window and ridge per style (wider windows gain under 3 % per style, round 21);
    # component 0 is the chosen joint Gaussian; floor (round 20): sends every left-out run back; margin (round 23,
    # with the controls): 0.1, where 0.05 left the left-out elderly clips' worst cell 1.054 x the joint Gaussian
    # (16 % of their windows filled by a style) and 0.1 sends all of them back (1.000 x), for 1 in-content validation
    # window-setting of 752 falling back (the mean 0.8087 -> 0.8088 x; before the controls 0.1 cost 2 %)
    # clusters (round 22), the groups where no clip name gives one: 7 clusters fill as the 7 named styles do
    # (mean 0.802 x the joint Gaussian against 0.809; 14 clusters: within 1 % of 7, twice the components);
    # controls (round 22, experiments/gaussian_controls.py): 0.865-1.000 x without them, mean 0.955
    # experiments/style_margin.py, Bandai val, 2026-12-25 (round 23; round 20: 2026-12-24; and left-out elderly / run / youthful clips)
    "style_gaussian": {"half_width": 12, "ridge_cm2": 1e-4, "margin": 0.1, "floor": 1.2, "clusters": 7,
                       "controls": True},
}

#: Round 6's joint Gaussian, window 12 and ridge (`starts.parse_start` syntax): the start `map`'s
#: settings were chosen from, and a GapFlow's base (kept when round 21 widened the baseline's window).
# experiments/choose_map.py, Bandai val, 2026-12-15 (round 6): the joint Gaussian with its chosen window and ridge
JOINT_START = "joint_gaussian:half_width=12,ridge_cm2=1e-4,controls=false"

#: `map`'s start: the style mixture of joint Gaussians, which falls back to the chosen joint
#: Gaussian's fill for a take like no training style; `map`'s settings are kept from `JOINT_START`.
# map from it is 0.63-0.71 x the joint Gaussian on the right arm, against 0.76-0.84 from the joint Gaussian
# experiments/style_start.py, Bandai val, 2026-12-24 (round 20)
MAP_START = "style_gaussian"

#: `map`'s out-of-content guard (`guard.py`): a take whose typicality lies below this quantile of
#: the checkpoint's validation reference keeps its start; 0 = off.
# experiments/choose_guard.py, Bandai val + the left-out "elderly" training clips, 2026-12-18 (round 10): every
# quantile caught every elderly window; 0.01 is the largest costing <= 2 % in content in every setting
GUARD_QUANTILE = 0.01

#: Draws a GapFlow fill (`gapfill.gap_fill`) averages.
# provisional (round 9): set before the validation study experiments/choose_gap.py ran
GAP_SAMPLES = 16
#: Whether a GapFlow fill is fitted to the take's bone lengths afterwards (`bone_fit.fit_bones`).
# provisional (round 9): set before the validation study experiments/choose_gap.py ran
GAP_BONE_FIT = False
#: What a GapFlow with a mean head fills with: ``draws`` (their mean) or ``head`` (`gapfill.gap_fill`).
# provisional (round 9): set before the validation study experiments/choose_gap.py ran
GAP_ESTIMATE = "draws"

#: What a kind without a chosen setting gets: no steps (`map` returns its start).
NOT_CHOSEN = {"steps": 0}


def chosen_settings(model_or_kind: Any, info: Mapping[str, Any] | None = None) -> dict:
    """`map`'s settings chosen on validation for a model kind ("mg", "smg", "stmg") or a loaded
    model (its ``config.model``): the checkpoint's own ``map_settings`` when `info` (what
    `checkpoint.load_checkpoint` returns beside the model) carries them, else the kind's
    `MAP_SETTINGS`, else `NOT_CHOSEN`.  A fresh dict of `MapConfig` fields."""
    own = (info or {}).get("map_settings")
    if own is not None:
        return dict(own)
    kind = model_or_kind if isinstance(model_or_kind, str) else model_or_kind.config.model
    return dict(MAP_SETTINGS.get(kind, NOT_CHOSEN))
