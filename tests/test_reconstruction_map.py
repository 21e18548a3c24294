"""`reconstruction.map_impute`: the exact-likelihood gap fill (`reconstruct --procedure map`),
its settings and the values chosen on validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.features import split
from graphmoglow.reconstruction.map_config import MapConfig
from graphmoglow.reconstruction.map_objective import crops as _crops
from graphmoglow.reconstruction import map_optimise
from graphmoglow.reconstruction.map_optimise import map_impute

from gen_fixtures import tiny_model


def _take(model, data, hide_frames=slice(0, 4), joints=(18, 19, 20)):
    clips = data[:4].astype(np.float32)
    hidden = np.zeros(clips.shape[:2] + (model.n_joints,), dtype=bool)
    hidden[:, hide_frames, list(joints)] = True
    start = clips.copy()
    pose = split(start)[0]
    pose[hidden] += 3.0  # a start 3 cm off in every coordinate
    start[..., : model.pose_dim] = pose.reshape(*pose.shape[:2], -1)
    return clips, hidden, start


def test_crops_cover_hidden_frames_plus_history_on_both_sides():
    hidden = np.zeros((3, 40, 2), dtype=bool)
    hidden[0, 0:5, 0] = True      # at the start: crop [0, 13)
    hidden[1, 20:25, 1] = True    # inside: [16, 29)
    hidden[2, 36:40, 0] = True    # at the end: clamped to [27, 40)
    starts, length = _crops(hidden, 4)
    assert length == 5 + 2 * 4
    assert starts.tolist() == [0, 16, 27]


@pytest.mark.parametrize("kind", ["mg", "stmg"])
def test_map_raises_the_likelihood_and_keeps_observed_entries(kind):
    model, data = tiny_model(kind)
    clips, hidden, start = _take(model, data)
    out, rep = map_impute(model, clips, hidden, start, MapConfig(steps=15, lr=0.3))
    pose_in, pose_out = split(clips)[0], split(out)[0]
    assert np.array_equal(pose_out[~hidden], pose_in[~hidden])           # observed: bit-identical
    assert np.array_equal(split(out)[1], split(clips)[1])                # controls too
    assert not np.array_equal(pose_out[hidden], split(start)[0][hidden])  # it moved
    assert np.isfinite(out).all()
    assert (rep.final_objective > rep.start_objective).all()
    # The reported objective is the take's log-likelihood at the result (forward + reverse).
    assert out.dtype == clips.dtype


def test_map_objective_matches_the_model_likelihood_of_the_crop():
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    _, rep = map_impute(model, clips, hidden, start, MapConfig(steps=0, directions="forward"))
    starts, length = _crops(hidden, model.history)
    full = clips.copy()
    pose = split(full)[0]
    pose[hidden] = split(start)[0][hidden]
    full[..., : model.pose_dim] = pose.reshape(*pose.shape[:2], -1)
    with torch.no_grad():
        ref = model.log_prob(torch.from_numpy(full[:, starts[0] : starts[0] + length])).sum(1).numpy()
    np.testing.assert_allclose(rep.start_objective, ref, rtol=1e-5)


def test_map_runs_in_the_models_dtype():
    model, data = tiny_model("stmg")
    model = model.double()
    clips, hidden, start = _take(model, data)
    out, rep = map_impute(model, clips.astype(np.float64), hidden, start.astype(np.float64), MapConfig(steps=3))
    assert out.dtype == np.float64 and rep.final_objective.dtype == np.float64


def test_map_bad_input_and_nothing_hidden():
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    bad = start.copy()
    bad[0, 0, 18 * 3] = np.nan
    with pytest.raises(GraphMoGlowError, match="NaN"):
        map_impute(model, clips, hidden, bad)
    with pytest.raises(GraphMoGlowError, match="do not fit"):
        map_impute(model, clips, hidden[:, :5], start)
    with pytest.raises(GraphMoGlowError, match="directions"):
        map_impute(model, clips, hidden, start, MapConfig(directions="sideways"))
    out, _ = map_impute(model, clips, np.zeros_like(hidden), start)
    assert np.array_equal(out, clips)


def test_history_from_defaults_to_the_clips_and_only_feeds_the_conditioning():
    model, data = tiny_model("stmg")
    x = torch.from_numpy(data[:2].astype(np.float32))
    with torch.no_grad():
        ref = model.log_prob(x)
        np.testing.assert_array_equal(model.log_prob(x, history_from=x.clone()).numpy(), ref.numpy())
        other = x.clone()
        other[:, model.history :] += 5.0  # frames >= H are scored from x, conditioned on `other`
        assert not torch.allclose(model.log_prob(x, history_from=other), ref)
    with pytest.raises(GraphMoGlowError, match="history_from"):
        model.log_prob(x, history_from=x[:, :-1])


@pytest.mark.parametrize("kind", ["mg", "stmg"])
def test_local_objective_scores_a_hidden_entry_only_as_a_frame(kind):
    # Hidden only in the first H frames, forward direction: those frames are conditioning only,
    # so the local objective has no gradient there (the start comes back), the joint one moves them.
    model, data = tiny_model(kind)
    clips, hidden, start = _take(model, data, hide_frames=slice(0, model.history))
    local, rep = map_impute(model, clips, hidden, start, MapConfig(steps=5, directions="forward", objective="local"))
    assert np.array_equal(split(local)[0][hidden], split(start)[0][hidden])
    # the same values scored again: equal up to float32 summation order (which differs between
    # CPU kernels: AVX2 and AVX-512 round the last bit differently)
    np.testing.assert_allclose(rep.final_objective, rep.start_objective, rtol=1e-6)
    joint, _ = map_impute(model, clips, hidden, start, MapConfig(steps=5, directions="forward", objective="joint"))
    assert not np.array_equal(split(joint)[0][hidden], split(start)[0][hidden])
    # With the reverse direction the same frames are scored, and the local objective moves them.
    both, rep = map_impute(model, clips, hidden, start, MapConfig(steps=5, objective="local"))
    assert not np.array_equal(split(both)[0][hidden], split(start)[0][hidden])
    assert (rep.final_objective > rep.start_objective).all()
    with pytest.raises(GraphMoGlowError, match="objective"):
        MapConfig(objective="greedy").validate()


def test_chosen_map_config_takes_the_model_kinds_settings_and_ignores_none_overrides():
    from graphmoglow.reconstruction.chosen import MAP_SETTINGS, chosen_settings
    from graphmoglow.reconstruction.map_config import chosen_map_config

    cfg = chosen_map_config("mg", steps=None, lr=0.5)
    assert cfg.steps == MAP_SETTINGS["mg"]["steps"] and cfg.lr == 0.5
    assert chosen_map_config("unknown-kind").steps == 0  # no setting chosen: map returns its start
    with pytest.raises(TypeError):
        chosen_map_config("mg", stepz=3)
    # a checkpoint's own settings (its info) win over the kind's; a fresh dict each time
    assert chosen_settings("mg", {"map_settings": {"steps": 7}}) == {"steps": 7}
    chosen_settings("mg")["steps"] = -1
    assert chosen_settings("mg") == MAP_SETTINGS["mg"]


def test_every_chosen_value_has_one_provenance_line():
    # chosen.py: each chosen value is preceded by a comment naming the script, the split and the date
    import re
    from pathlib import Path

    import graphmoglow.reconstruction.chosen as chosen

    lines = Path(chosen.__file__).read_text().splitlines()
    values = [i for i, ln in enumerate(lines) if re.match(r'\s*("(mg|smg|stmg|st_gaussian|joint_gaussian|style_gaussian)":|MAP_START =|JOINT_START =)', ln)]
    assert len(values) == 8
    for i in values:
        assert re.match(r"\s*# experiments/\w+\.py, Bandai val, 2026-12-\d\d", lines[i - 1]), lines[i - 1]


def test_short_runs_finds_interior_runs_shorter_than_the_limit_per_marker():
    from graphmoglow.reconstruction.map_objective import short_runs

    hidden = np.zeros((2, 12, 3), dtype=bool)
    hidden[0, 0:3, 0] = True     # 3 frames at the start: an edge
    hidden[0, 5:10, 0] = True    # 5 frames: optimised
    hidden[0, 4:8, 1] = True     # 4 frames inside: short
    hidden[1, 8:12, 2] = True    # 4 frames at the end: an edge, optimised whatever its length
    short = short_runs(hidden, 5)
    expected = np.zeros_like(hidden)
    expected[0, 4:8, 1] = True
    assert np.array_equal(short, expected)
    assert not short_runs(hidden, 0).any() and not short_runs(hidden, 1).any()


def test_min_gap_keeps_the_start_on_short_gaps_and_optimises_the_rest():
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data, hide_frames=slice(0, 4))
    hidden[:, 10:12, 5] = True  # a 2-frame gap elsewhere
    pose = split(start)[0]
    pose[:, 10:12, 5] = split(clips)[0][:, 10:12, 5] + 3.0
    start[..., : model.pose_dim] = pose.reshape(*pose.shape[:2], -1)
    out, _ = map_impute(model, clips, hidden, start, MapConfig(steps=5, lr=0.3, min_gap=3))
    res, st = split(out)[0], split(start)[0]
    assert np.array_equal(res[:, 10:12, 5], st[:, 10:12, 5])        # 2 frames < 3: the start
    assert not np.array_equal(res[:, 0:4, 18:21], st[:, 0:4, 18:21])  # 4 frames: optimised
    assert np.array_equal(res[~hidden], split(clips)[0][~hidden])


def test_gaussian_anchor_with_precision_2i_is_the_euclidean_anchor():
    from graphmoglow.reconstruction.baselines import FramePrecision

    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    n, t_len, m = hidden.shape
    group = np.where(hidden.any(axis=2), 0, -1)
    prec = FramePrecision(group, 2.0 * np.eye(3 * m)[None])  # 1/2 d^T (2 I) d = |d|^2
    euclid, rep_e = map_impute(model, clips, hidden, start, MapConfig(steps=8, lr=0.3, anchor=0.5))
    gauss, rep_g = map_impute(model, clips, hidden, start,
                              MapConfig(steps=8, lr=0.3, anchor=0.5, anchor_metric="gaussian"), start_precision=prec)
    assert np.allclose(gauss, euclid, atol=1e-4)
    assert np.allclose(rep_g.final_objective, rep_e.final_objective, rtol=1e-5, atol=1e-3)
    # A sharper precision holds the result nearer its start.
    sharp, _ = map_impute(model, clips, hidden, start, MapConfig(steps=8, lr=0.3, anchor=0.5, anchor_metric="gaussian"),
                          start_precision=FramePrecision(group, 2e4 * np.eye(3 * m)[None]))
    moved = lambda out: np.abs(split(out)[0][hidden] - split(start)[0][hidden]).mean()  # noqa: E731
    assert moved(sharp) < 0.5 * moved(euclid)


def test_joint_anchor_with_a_block_diagonal_precision_is_the_gaussian_anchor():
    import scipy.sparse

    from graphmoglow.reconstruction.baselines import FramePrecision, TakePrecision

    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    hidden[:, 10:12, 5] = True  # an interior gap shorter than min_gap 3 below
    n, t_len, m = hidden.shape
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3 * m, 3 * m))
    block = a @ a.T / (3 * m) + np.eye(3 * m)  # a dense per-frame precision
    group = np.where(hidden.any(axis=2), 0, -1)
    frame = FramePrecision(group, block[None])
    mats = []  # the same numbers as one matrix over each take's hidden entries (frame, coordinate)
    for hid in np.repeat(hidden, 3, axis=-1):
        mats.append(scipy.sparse.block_diag([block[np.ix_(r, r)] for r in hid if r.any()], format="csr"))
    for min_gap in (0, 3):  # with min_gap, the kept entries leave the joint precision
        cfg = dict(steps=8, lr=0.3, anchor=0.5, interior_anchor=2.0, min_gap=min_gap)
        gauss, rep_g = map_impute(model, clips, hidden, start, MapConfig(**cfg, anchor_metric="gaussian"),
                                  start_precision=frame)
        joint, rep_j = map_impute(model, clips, hidden, start, MapConfig(**cfg, anchor_metric="joint"),
                                  start_precision=TakePrecision(mats))
        assert np.allclose(joint, gauss, atol=1e-4)
        assert np.allclose(rep_j.final_objective, rep_g.final_objective, rtol=1e-5, atol=1e-3)
    with pytest.raises(GraphMoGlowError, match="joint precision"):
        map_impute(model, clips, hidden, start, MapConfig(steps=2, anchor=0.5, anchor_metric="joint"),
                   start_precision=frame)
    with pytest.raises(GraphMoGlowError, match="does not fit"):
        map_impute(model, clips, hidden, start, MapConfig(steps=2, anchor=0.5, anchor_metric="joint"),
                   start_precision=TakePrecision(mats[:-1] + [mats[-1][:3, :3]]))


def test_gaussian_anchor_needs_a_fitting_precision():
    from graphmoglow.reconstruction.baselines import FramePrecision

    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    cfg = MapConfig(steps=2, anchor=0.5, anchor_metric="gaussian")
    with pytest.raises(GraphMoGlowError, match="precision"):
        map_impute(model, clips, hidden, start, cfg)
    with pytest.raises(GraphMoGlowError, match="does not fit"):
        map_impute(model, clips, hidden, start, cfg, start_precision=FramePrecision(np.zeros((1, 2), int), np.eye(3)[None]))
    with pytest.raises(GraphMoGlowError, match="anchor metric"):
        MapConfig(anchor_metric="mahalanobis").validate()


def test_interior_anchor_weighs_interior_gaps_apart_from_edge_gaps():
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)  # frames 0-3 hidden: an edge gap
    hidden[:, 9:12, 5] = True  # and an interior one
    pose = split(start)[0]
    pose[:, 9:12, 5] = split(clips)[0][:, 9:12, 5] + 3.0
    start[..., : model.pose_dim] = pose.reshape(*pose.shape[:2], -1)
    moved = lambda out, sl: np.abs(split(out)[0][sl] - split(start)[0][sl]).max()  # noqa: E731
    edge, inner = (slice(None), slice(0, 4), [18, 19, 20]), (slice(None), slice(9, 12), 5)
    same, _ = map_impute(model, clips, hidden, start, MapConfig(steps=8, lr=0.3, anchor=0.5, interior_anchor=0.5))
    plain, _ = map_impute(model, clips, hidden, start, MapConfig(steps=8, lr=0.3, anchor=0.5))
    assert np.array_equal(same, plain)  # None = the anchor
    held, _ = map_impute(model, clips, hidden, start, MapConfig(steps=8, lr=0.3, anchor=0.5, interior_anchor=1e6))
    assert moved(held, inner) < 0.05 * moved(plain, inner) and moved(held, edge) > 0.3


def test_tol_zero_runs_every_step_and_a_large_tol_stops_early():
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    _, every = map_impute(model, clips, hidden, start, MapConfig(steps=15, lr=0.3, tol=0.0, patience=2))
    assert every.iterations == [15]
    _, early = map_impute(model, clips, hidden, start, MapConfig(steps=15, lr=0.3, tol=1e6, patience=2))
    assert early.iterations[0] < 15


def test_min_steps_holds_the_early_stop_and_the_trace_is_what_it_reads():
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    _, early = map_impute(model, clips, hidden, start, MapConfig(steps=15, lr=0.3, tol=1e6, patience=2))
    assert early.iterations == [2]  # a huge tol stops as soon as `patience` iterations exist
    _, held = map_impute(model, clips, hidden, start, MapConfig(steps=15, lr=0.3, tol=1e6, patience=2, min_steps=9))
    assert held.iterations == [9]
    trace = held.traces[0]
    assert trace.shape == (10,) and np.all(np.diff(trace) >= 0)  # the best objective, one entry per iteration
    # the trace is the batch's best objective per hidden entry: at the end, the final objectives' sum
    n_hidden = 3 * int(hidden.sum())
    np.testing.assert_allclose(trace[-1], held.final_objective.sum() / n_hidden, rtol=1e-5)
    with pytest.raises(GraphMoGlowError, match="min_steps"):
        MapConfig(min_steps=-1).validate()


def test_interior_objective_scores_conditioning_only_inside_gaps():
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)  # frames 0-3 hidden: an edge gap
    inner = np.zeros_like(hidden)
    inner[:, 9:13, 5] = True  # an interior gap alone
    run = lambda h, **kw: map_impute(model, clips, h, start, MapConfig(steps=6, lr=0.3, **kw))[0]  # noqa: E731
    # None = the objective; "joint" inside and "local" at the edges is each where it applies
    assert np.array_equal(run(hidden, objective="local", interior_objective=None), run(hidden, objective="local"))
    np.testing.assert_allclose(run(inner, objective="local", interior_objective="joint"),
                               run(inner, objective="joint"), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(run(hidden, objective="local", interior_objective="joint"),
                               run(hidden, objective="local"), rtol=1e-6, atol=1e-6)
    both = hidden | inner  # mixed: neither pure objective
    mixed = run(both, objective="local", interior_objective="joint")
    assert not np.allclose(mixed, run(both, objective="local")) and not np.allclose(mixed, run(both, objective="joint"))
    with pytest.raises(GraphMoGlowError, match="interior objective"):
        MapConfig(interior_objective="global").validate()


def test_workers_run_batches_side_by_side_with_the_same_result(monkeypatch):
    monkeypatch.setattr(map_optimise, "SIDES_MAX_TAKES", 0)  # batches side by side, not directions
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    clips, hidden, start = (np.concatenate([a] * 3) for a in (clips, hidden, start))  # more takes than one batch
    n = len(clips)
    threads = torch.get_num_threads()
    one, rep1 = map_impute(model, clips, hidden, start, MapConfig(steps=4, lr=0.3, batch_size=-(-n // 2)))
    two, rep2 = map_impute(model, clips, hidden, start, MapConfig(steps=4, lr=0.3, workers=2))
    np.testing.assert_allclose(two, one, rtol=1e-6, atol=1e-6)  # the same two batches, one thread each
    assert len(rep2.iterations) == 2 and np.array_equal(split(two)[1], split(clips)[1])
    np.testing.assert_allclose(rep2.final_objective, rep1.final_objective, rtol=1e-6)
    assert torch.get_num_threads() == threads  # restored
    with pytest.raises(GraphMoGlowError, match="workers"):
        MapConfig(workers=0).validate()


def test_far_apart_gaps_of_a_take_are_filled_as_their_own_crops():
    from graphmoglow.reconstruction.map_optimise import SEPARATE_FRAMES, gap_clusters
    from motion_fixtures import walking_clips

    model, _ = tiny_model("mg")
    h = model.history
    far = 2 * h + SEPARATE_FRAMES + 1
    take = walking_clips(1, 10 + 6 + far + 6 + 10, np.random.default_rng(3)).astype(np.float32)
    hidden = np.zeros(take.shape[:2] + (model.n_joints,), dtype=bool)
    a, b = 10, 10 + 6 + far  # two 6-frame gaps, `far` observed frames apart
    hidden[0, a : a + 6, [18, 19]] = True
    hidden[0, b : b + 6, [5]] = True
    rows, own = gap_clusters(hidden, 2 * h + SEPARATE_FRAMES)
    assert rows.tolist() == [0, 0] and own[0, a : a + 6].any() and not own[0, b:].any() and own[1, b : b + 6].any()
    bridged = hidden.copy()
    bridged[0, a + 20, 3] = True  # a third gap between them: one cluster
    assert len(gap_clusters(bridged, 2 * h + SEPARATE_FRAMES)[0]) == 1
    start = take.copy()
    pose = split(start)[0]
    pose[hidden] += 3.0
    start[..., : model.pose_dim] = pose.reshape(*pose.shape[:2], -1)
    cfg = MapConfig(steps=4, directions="forward", objective="local")
    whole, report = map_impute(model, take, hidden, start, cfg)
    # the same as two takes with one gap each (the other gap at its start values)
    two = np.concatenate([take, take])
    for r in range(2):
        other = np.repeat(hidden[0] & ~own[r], 3, -1)
        two[r, :, : model.pose_dim] = np.where(other, start[0, :, : model.pose_dim], two[r, :, : model.pose_dim])
    apart, rep2 = map_impute(model, two, own, np.concatenate([start, start]), cfg)
    for r in range(2):
        assert np.array_equal(split(whole)[0][0][own[r]], split(apart)[0][r][own[r]])
    assert report.final_objective[0] == pytest.approx(rep2.final_objective.sum(), rel=1e-6)
    assert np.array_equal(whole[..., model.pose_dim :], take[..., model.pose_dim :])
    assert np.array_equal(split(whole)[0][~hidden], split(take)[0][~hidden])  # observed, bit for bit


def test_gradient_free_directions_are_those_no_hidden_entry_is_scored_in():
    from graphmoglow.reconstruction.map_objective import gradient_free_directions

    h, hidden = 4, np.zeros((2, 13, 3), dtype=bool)
    hidden[:, 0:4, 1] = True  # the first H frames: conditioning of the forward take only
    assert gradient_free_directions(hidden, h, "none", "none") == (True, False)
    assert gradient_free_directions(hidden, h, "all", "all") == (False, False)  # the joint objective
    assert gradient_free_directions(hidden[:, ::-1], h, "none", "none") == (False, True)  # the last H frames
    hidden[1, 6, 0] = True  # one entry at a scored frame of both directions
    assert gradient_free_directions(hidden, h, "none", "none") == (False, False)


@pytest.mark.parametrize("kind", ["mg", "stmg"])
def test_skipping_the_gradient_free_direction_changes_nothing(kind, monkeypatch):
    # The paper protocol's shape: hidden in the first H frames, the local objective, both
    # directions: the forward term is scored without autograd, and map's result and objectives
    # are those of the run that differentiates it.
    from graphmoglow.reconstruction import map_objective

    model, data = tiny_model(kind)
    clips, hidden, start = _take(model, data, hide_frames=slice(0, model.history))
    cfg = MapConfig(steps=6, lr=0.3, objective="local", bone=1.0)
    fast, rep_fast = map_impute(model, clips, hidden, start, cfg)
    monkeypatch.setattr(map_objective, "SKIP_GRADIENT_FREE", False)
    slow, rep_slow = map_impute(model, clips, hidden, start, cfg)
    assert not np.array_equal(split(fast)[0][hidden], split(start)[0][hidden])  # it moved
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-5)
    np.testing.assert_allclose(rep_fast.final_objective, rep_slow.final_objective, rtol=1e-6)


def test_batches_are_balanced_over_the_workers():
    from graphmoglow.reconstruction.map_optimise import batch_slices

    sizes = lambda *a: [s.stop - s.start for s in batch_slices(*a)]  # noqa: E731
    assert sizes(174, 64, 1) == [58, 58, 58]
    assert sizes(174, 64, 2) == [44, 44, 44, 42]  # two rounds of two, not 64 + 64 then 46
    assert sizes(3, 64, 2) == [2, 1] and sizes(1, 64, 4) == [1]
    covered = np.concatenate([np.arange(s.start, s.stop) for s in batch_slices(131, 16, 3)])
    assert np.array_equal(covered, np.arange(131)) and len(batch_slices(131, 16, 3)) % 3 == 0


def test_small_batches_run_in_fp32_even_when_bf16_is_asked(monkeypatch):
    # bf16's fixed cost per call outweighs its faster arithmetic on a few takes: below
    # BF16_MIN_BATCH takes a batch, map runs fp32 (the same result as asking for fp32).
    from graphmoglow.reconstruction import map_optimise

    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    seen = []
    monkeypatch.setattr(type(model), "set_bf16", lambda self, on: seen.append(on))
    map_impute(model, clips, hidden, start, MapConfig(steps=1, bf16=True))
    monkeypatch.setattr(map_optimise, "BF16_MIN_BATCH", 1)
    map_impute(model, clips, hidden, start, MapConfig(steps=1, bf16=True))
    assert seen[0] is False and seen[2] is True  # each call sets, then restores
    monkeypatch.undo()
    _, rep = map_impute(model, clips, hidden, start, MapConfig(steps=1, bf16=True))
    assert rep.bf16 is False  # the report says what ran


def test_the_frames_before_the_first_hidden_one_are_split_off_exactly(monkeypatch):
    # Gaps at different places in one batch, the joint objective inside gaps and the local one at
    # the edges (a per-entry conditioning mask): the frames before each direction's first hidden
    # frame are scored without autograd, their state handed on -- the same fill as without.
    from graphmoglow.reconstruction import map_objective

    monkeypatch.setattr(map_optimise, "SIDES_MAX_TAKES", 0)  # one process: its calls are counted here
    model, data = tiny_model("mg")
    clips = data[:4].astype(np.float32)
    t_len, h = clips.shape[1], model.history
    hidden = np.zeros(clips.shape[:2] + (model.n_joints,), bool)
    hidden[0:2, 0:2, 18:21] = True  # edge gaps (the local objective)
    hidden[2:4, 2:4, 5] = True      # interior gaps (the joint one): the reversed takes' first hidden frame is 2H - 2
    assert 2 * h - 2 > h + 1 and t_len > 4 + 2 * h
    calls = []
    real = type(model).log_prob_and_state
    monkeypatch.setattr(type(model), "log_prob_and_state",
                        lambda self, *a, **k: calls.append(torch.is_grad_enabled()) or real(self, *a, **k))
    start = clips.copy()
    pose = split(start)[0]
    pose[hidden] += 2.0
    start[..., : model.pose_dim] = pose.reshape(*pose.shape[:2], -1)
    cfg = MapConfig(steps=5, lr=0.3, objective="local", interior_objective="joint", bone=1.0)
    fast, rep_fast = map_impute(model, clips, hidden, start, cfg)
    split_calls, calls[:] = len(calls), []
    monkeypatch.setattr(map_objective, "SKIP_GRADIENT_FREE", False)
    slow, rep_slow = map_impute(model, clips, hidden, start, cfg)
    assert split_calls == len(calls) + 1  # the head once: its frames are all observed, the same at every call
    assert not np.array_equal(split(fast)[0][hidden], split(start)[0][hidden])
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-5)
    np.testing.assert_allclose(rep_fast.final_objective, rep_slow.final_objective, rtol=1e-6)


def test_map_density_scores_each_direction_with_its_own_flows():
    # A MapDensity's objective is the weighted sum of its flows' log-likelihoods per direction:
    # checked against the flows' own log_prob on the forward and the reversed take; one flow at
    # weights 0.5 + 0.5 is that flow alone.
    from graphmoglow.features import reverse
    from graphmoglow.reconstruction.density import MapDensity
    from graphmoglow.reconstruction.map_objective import bone_pairs, build_objective, short_runs

    fwd, data = tiny_model("mg", seed=0)
    rev, _ = tiny_model("mg", seed=1)
    clips = data[:3].astype(np.float64)
    fwd, rev = fwd.double(), rev.double()
    hidden = np.zeros(clips.shape[:2] + (fwd.n_joints,), bool)
    hidden[:, 6:9, 14:18] = True  # interior: both directions reach it
    cfg = MapConfig(steps=1, objective="local", anchor=0.0, bone=0.0)
    length = clips.shape[1]
    starts = np.zeros(3, np.int64)
    args = (clips, hidden, clips, starts, length, bone_pairs(fwd.skeleton.parents), cfg, None,
            np.zeros(hidden.shape), short_runs(hidden, length + 1))
    x0 = torch.as_tensor(split(clips)[0])
    with torch.no_grad():
        got = build_objective(MapDensity([(fwd, 1.0)], [(rev, 1.0)]), *args)(x0)
        mixed = build_objective(MapDensity([(fwd, 0.25), (rev, 0.75)]), *args)(x0)
        halves = build_objective(MapDensity([(fwd, 0.5), (fwd, 0.5)]), *args)(x0)
        plain = build_objective(fwd, *args)(x0)
        seq = torch.as_tensor(clips)
        back = torch.as_tensor(np.stack([reverse(c) for c in clips]))
        want = fwd.log_prob(seq).sum(1) + rev.log_prob(back).sum(1)
        want_mixed = (0.25 * (fwd.log_prob(seq) + fwd.log_prob(back)).sum(1)
                      + 0.75 * (rev.log_prob(seq) + rev.log_prob(back)).sum(1))
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(mixed, want_mixed, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(halves, plain, rtol=1e-12, atol=1e-9)
    assert not torch.allclose(got, plain)


def test_map_density_refuses_flows_that_do_not_fit():
    from graphmoglow.reconstruction.density import MapDensity

    a, _ = tiny_model("mg", history=4)
    b, _ = tiny_model("mg", history=3)
    with pytest.raises(GraphMoGlowError, match="share skeleton, history"):
        MapDensity([(a, 1.0)], [(b, 1.0)])


def test_map_with_a_density_leaves_its_flows_as_it_found_them():
    # map freezes the flows in eval mode and restores their mode and precision afterwards; a
    # density of eval-mode flows must not come back in training mode (dropout on: the guard's
    # typicality after map would be noisy)
    from graphmoglow.reconstruction.density import MapDensity

    a, data = tiny_model("mg", seed=0)
    b, _ = tiny_model("mg", seed=1)
    a.eval(), b.eval()
    clips = data[:2].astype(np.float32)
    hidden = np.zeros(clips.shape[:2] + (a.n_joints,), bool)
    hidden[:, :3, 18:21] = True
    map_impute(MapDensity([(a, 0.5), (b, 0.5)]), clips, hidden, clips.copy(), MapConfig(steps=2))
    assert not a.training and not b.training
    assert all(p.requires_grad for p in a.parameters())


def test_directions_side_by_side_give_the_same_fill_and_objective(monkeypatch):
    model, data = tiny_model("mg")
    clips, hidden, start = _take(model, data)
    inner = hidden.copy()
    inner[:, 9:13, 5] = True  # an interior gap too: both directions carry a gradient
    threads = torch.get_num_threads()
    cfg = MapConfig(steps=5, lr=0.3, workers=2, interior_objective="joint", objective="local")
    assert map_optimise.directions_side_by_side(cfg, len(clips))
    assert not map_optimise.directions_side_by_side(MapConfig(workers=2, directions="forward"), len(clips))
    assert not map_optimise.directions_side_by_side(cfg, 2 * map_optimise.SIDES_MAX_TAKES)
    sides, rep_s = map_impute(model, clips, inner, start, cfg)  # forked processes where the OS forks
    monkeypatch.setattr(map_optimise, "forks_here", lambda model: False)
    threads_, _ = map_impute(model, clips, inner, start, cfg)  # threads
    np.testing.assert_array_equal(threads_, sides)
    monkeypatch.setattr(map_optimise, "SIDES_MAX_TAKES", 0)
    one, rep_1 = map_impute(model, clips, inner, start, MapConfig(steps=5, lr=0.3, interior_objective="joint",
                                                                 objective="local", batch_size=len(clips)))
    assert len(rep_s.iterations) == 1  # one batch, its two directions on two threads
    assert not np.allclose(one, start)  # the iterations moved the fill
    np.testing.assert_allclose(sides, one, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(rep_s.final_objective, rep_1.final_objective, rtol=1e-5)
    assert np.array_equal(split(sides)[1], split(clips)[1]) and torch.get_num_threads() == threads


def test_workers_are_forked_processes_on_the_cpu_and_threads_elsewhere():
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    model, _ = tiny_model("mg")
    pool, results = map_optimise._worker_pool(model, lambda sl: sl.start, [slice(0, 1), slice(1, 2)], 2)
    try:
        assert list(results) == [0, 1]
        forks = "fork" in mp.get_all_start_methods()
        assert isinstance(pool, ProcessPoolExecutor if forks else ThreadPoolExecutor)
    finally:
        pool.shutdown()

    class OnAnotherDevice:  # a model whose tensors are not on the CPU: never forked
        mean = torch.zeros(1, device="meta")

    pool, results = map_optimise._worker_pool(OnAnotherDevice(), lambda sl: sl.start, [slice(3, 4)], 2)
    assert isinstance(pool, ThreadPoolExecutor) and list(results) == [3]
    pool.shutdown()


def test_a_failing_direction_process_stops_map_with_its_error():
    from graphmoglow.reconstruction.side_processes import SideProcesses, forks_here

    model, _ = tiny_model("mg")
    if not forks_here(model):
        pytest.skip("this OS does not fork")

    def broken(q, grad):
        raise ValueError("no such frame")

    pool = SideProcesses()
    pool.start([lambda q, grad: (q.sum(dim=(1, 2, 3)), 2 * q if grad else None), broken])
    try:
        with pytest.raises(GraphMoGlowError, match="ValueError: no such frame"):
            pool(torch.ones(2, 3, 4, 3), True)
    finally:
        pool.close()
    pool.start([lambda q, grad: (q.sum(dim=(1, 2, 3)), 2 * q if grad else None)])
    (value, g), = pool(torch.ones(2, 3, 4, 3), True)
    assert value.tolist() == [36.0, 36.0] and torch.equal(g, torch.full((2, 3, 4, 3), 2.0))
    pool.close()


@pytest.mark.parametrize("kind", ["paper", "interior"])
def test_split_conditioning_changes_no_fill(kind, monkeypatch):
    # map with the MG's constant conditioning projected once per batch and direction against the
    # whole conditioning at every iterate: the same fill and objectives (float rounding), on the
    # paper protocol's shape (local objective) and on interior gaps (the joint one inside).
    from graphmoglow.nets import recurrent
    from graphmoglow.reconstruction import map_objective

    monkeypatch.setattr(recurrent, "SPLIT_MIN_BATCH", 1)
    monkeypatch.setattr(map_optimise, "SIDES_MAX_TAKES", 0)  # one process: its calls are counted here
    calls = []
    real = recurrent.CouplingNet._split_lstm
    monkeypatch.setattr(recurrent.CouplingNet, "_split_lstm",
                        lambda self, *a: calls.append(torch.is_grad_enabled()) or real(self, *a))
    model, data = tiny_model("mg", lstm_layers=2)
    h = model.history
    clips, hidden, start = _take(model, data, hide_frames=slice(0, h) if kind == "paper" else slice(h + 1, h + 4))
    cfg = MapConfig(steps=6, lr=0.3, objective="local", interior_objective="joint", bone=1.0)
    fast, rep_fast = map_impute(model, clips, hidden, start, cfg)
    assert calls
    if kind == "paper":  # the forward take, gradient-free, is scored for its value through the split path too
        n_split = calls.count(False)
        monkeypatch.setattr(map_objective, "SPLIT_GRADIENT_FREE", False)
        calls[:] = []
        mid, rep_mid = map_impute(model, clips, hidden, start, cfg)
        assert calls and n_split - calls.count(False) == len(model.flow.steps) * (cfg.steps + 1)
        np.testing.assert_allclose(fast, mid, rtol=0, atol=5e-5)
        np.testing.assert_allclose(rep_fast.final_objective, rep_mid.final_objective, rtol=1e-5)
    monkeypatch.setattr(map_objective, "SPLIT_CONDITIONING", False)
    calls[:] = []
    slow, rep_slow = map_impute(model, clips, hidden, start, cfg)
    assert not calls and not np.array_equal(split(fast)[0][hidden], split(start)[0][hidden])
    np.testing.assert_allclose(fast, slow, rtol=0, atol=5e-5)
    np.testing.assert_allclose(rep_fast.final_objective, rep_slow.final_objective, rtol=1e-5)
