"""`reconstruction.mirror`: `map`'s mirror average (a take and its mirror image filled together,
the two fills averaged) and the start's precision in mirrored coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.features import mirror, split
from graphmoglow.reconstruction import chosen_map_config
from graphmoglow.reconstruction.baselines import make_filler
from graphmoglow.reconstruction.map_config import MapConfig
from graphmoglow.reconstruction.map_optimise import map_impute
from graphmoglow.reconstruction.mirror import mirror_precision, mirrored_takes

from gen_fixtures import tiny_model


def _masked(model, data, seed=0):
    clips = data[:4].astype(np.float32)
    rng = np.random.default_rng(seed)
    hidden = np.zeros(clips.shape[:2] + (model.n_joints,), dtype=bool)
    hidden[:, 0:4, [17, 18, 19]] = True      # one side's arm at the take's start
    hidden[1, 8:11, [2, 3]] = True            # and an interior gap of two other joints
    hidden[2] |= rng.random(hidden[2].shape) < 0.1
    return clips, hidden


def _entries(x: np.ndarray, hidden: np.ndarray, i: int) -> np.ndarray:
    """Take i's hidden pose coordinates in the order of a precision's rows (frame, joint, xyz)."""
    return split(x)[0][i][hidden[i]].reshape(-1)


@pytest.mark.parametrize("how", ["take", "frame"])
def test_mirrored_precision_is_the_same_gaussian_in_mirrored_coordinates(how):
    model, data = tiny_model("mg")
    clips, hidden = _masked(model, data)
    name = "joint_gaussian" if how == "take" else "st_gaussian"
    start, precision = make_filler(name, half_width=2).fit(data).fill_as(clips, hidden, how)
    perm = model.skeleton.mirror_permutation()
    mirrored = mirror_precision(precision, hidden, perm)
    rng = np.random.default_rng(1)
    x = clips + rng.normal(size=clips.shape).astype(np.float32)
    xm, sm, hm = mirror(x, model.skeleton), mirror(start, model.skeleton), hidden[..., perm]
    for i in range(len(clips)):
        r, rm = _entries(x - start, hidden, i), _entries(xm - sm, hm, i)
        if how == "take":
            q, qm = r @ precision.matrices[i] @ r, rm @ mirrored.matrices[i] @ rm
        else:  # per frame: the block of each frame with something hidden, over its 3M coordinates
            q = qm = 0.0
            for t in np.flatnonzero(precision.group[i] >= 0):
                d, dm = split(x - start)[0][i, t].reshape(-1), split(xm - sm)[0][i, t].reshape(-1)
                mask = np.repeat(hidden[i, t], 3)
                d, dm = np.where(mask, d, 0.0), np.where(np.repeat(hm[i, t], 3), dm, 0.0)
                q += d @ precision.blocks[precision.group[i, t]] @ d
                qm += dm @ mirrored.blocks[mirrored.group[i, t]] @ dm
        assert q > 0
        np.testing.assert_allclose(qm, q, rtol=1e-9)


def test_mirror_average_is_the_mean_of_the_two_fills():
    model, data = tiny_model("mg")
    clips, hidden = _masked(model, data)
    start, precision = make_filler("joint_gaussian", half_width=2).fit(data).fill_as(clips, hidden, "take")
    pose = split(start)[0]
    pose[hidden] += 3.0  # a start 3 cm off, so that both fills move
    start[..., : model.pose_dim] = pose.reshape(*pose.shape[:2], -1)
    cfg = MapConfig(steps=15, lr=0.3, anchor=0.1, anchor_metric="joint", bone=1.0, tol=0.0)
    out, report = map_impute(model, clips, hidden, start, MapConfig(**{**cfg.__dict__, "mirror": "all"}),
                             start_precision=precision)
    plain, rep_plain = map_impute(model, clips, hidden, start, cfg, start_precision=precision)
    sk, perm = model.skeleton, model.skeleton.mirror_permutation()
    other, rep_other = map_impute(model, mirror(clips, sk), hidden[..., perm], mirror(start, sk), cfg,
                                  start_precision=mirror_precision(precision, hidden, perm))
    other = mirror(other, sk)
    pose, want = split(out)[0], 0.5 * (split(plain)[0] + split(other)[0])
    np.testing.assert_allclose(pose[hidden], want[hidden], atol=2e-4)
    assert np.array_equal(pose[~hidden], split(clips)[0][~hidden])      # observed: bit-identical
    assert np.array_equal(split(out)[1], split(clips)[1])               # controls too
    assert np.abs(split(plain)[0][hidden] - split(other)[0][hidden]).mean() > 0.05  # the two fills differ
    np.testing.assert_allclose(report.final_objective, 0.5 * (rep_plain.final_objective + rep_other.final_objective),
                               rtol=1e-4)


def test_mirror_is_chosen_by_default_and_can_be_switched_off():
    model, _ = tiny_model("mg")
    assert MapConfig().mirror == "off"                       # the bare algorithm
    assert chosen_map_config(model).mirror == "edges"        # what `reconstruct` runs
    assert chosen_map_config(model, {"map_settings": {"steps": 5, "mirror": "off"}}).mirror == "off"
    assert chosen_map_config(model, mirror="all").mirror == "all"
    with pytest.raises(GraphMoGlowError, match="mirror"):
        MapConfig(mirror="yes").validate()


def test_edges_mirror_only_takes_with_a_gap_at_their_first_or_last_frame():
    hidden = np.zeros((4, 20, 3), dtype=bool)
    hidden[0, 0:3, 1] = True        # at the start
    hidden[1, 5:9, 0] = True        # inside
    hidden[2, 17:20, 2] = True      # at the end
    assert mirrored_takes(hidden, "edges").tolist() == [True, False, True, False]
    assert mirrored_takes(hidden, "all").tolist() == [True, True, True, False]
    assert not mirrored_takes(hidden, "off").any()


def test_edges_mirror_leaves_interior_gaps_to_one_fill():
    model, data = tiny_model("mg")
    clips = data[:3].astype(np.float32)
    hidden = np.zeros(clips.shape[:2] + (model.n_joints,), dtype=bool)
    hidden[0, 0:4, [17, 18, 19]] = True   # an edge gap: mirrored
    hidden[1:, 7:10, [17, 18, 19]] = True  # interior gaps: one fill
    start = clips + 2.0
    cfg = MapConfig(steps=10, lr=0.3, tol=0.0)
    plain, _ = map_impute(model, clips, hidden, start, cfg)
    edges, _ = map_impute(model, clips, hidden, start, MapConfig(**{**cfg.__dict__, "mirror": "edges"}))
    np.testing.assert_allclose(split(edges)[0][1:], split(plain)[0][1:], atol=1e-4)
    assert np.abs(split(edges)[0][0] - split(plain)[0][0]).max() > 1e-3


def test_mirror_with_no_steps_returns_the_start():
    model, data = tiny_model("mg")
    clips, hidden = _masked(model, data)
    start = clips + 1.0
    out, _ = map_impute(model, clips, hidden, start, MapConfig(steps=0, mirror="all"))
    assert np.array_equal(split(out)[0][hidden], split(start)[0][hidden])
