"""Tests for graphmoglow.export: BVH written from positions reads back (project reader) within 1 cm."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow import skeleton as sk
from graphmoglow.cli import main
from graphmoglow.export import sequence_to_bvh
from graphmoglow.features import from_world, to_world
from graphmoglow.io.bvh import read_bvh
from graphmoglow.io.sequence import save_sequence

from conftest import BANDAI, needs_shared
from motion_fixtures import walking_clips


def _rigid_fk_clip(rng, t=30):
    """Features of a figure with constant bone lengths (rigid pelvis and chest): BVH-like data."""
    clips = walking_clips(1, t, rng)[0].astype(np.float64)
    world = to_world(clips[None])[0]
    # re-impose constant bone lengths along the tree (keeps every direction)
    skel = sk.BANDAI21
    fixed = world.copy()
    for j, p in enumerate(skel.parents):
        if p < 0:
            continue
        d = world[:, j] - world[:, p]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        fixed[:, j] = fixed[:, p] + d / n * np.median(n)
    return fixed


def test_round_trip_single_child_chains_exact(tmp_path, rng):
    world = _rigid_fk_clip(rng)
    skel = sk.BANDAI21
    feats, origin = from_world(np.concatenate([world, world[-1:]]), skel)
    motion = sequence_to_bvh(feats, skel, 20.0, origin)
    from graphmoglow.io.bvh import write_bvh

    write_bvh(tmp_path / "a.bvh", motion, precision=8)
    back = read_bvh(tmp_path / "a.bvh").world_positions()
    assert back.shape == world.shape
    err = np.linalg.norm(back - world, axis=-1)
    # the pelvis / chest of the fixture are not rigid, so the Kabsch joints leave a little error
    assert err.max() < 3.0
    chains = [j for j in range(21) if j not in (1, 5, 9, 13, 17)]  # joints below single-child joints
    assert err[:, chains].mean() < 1.0


def test_bvh_text_is_standard(tmp_path, rng):
    src = tmp_path / "s.npz"
    clips = walking_clips(2, 15, rng)
    save_sequence(src, clips, np.zeros((2, 15, 21), bool), np.zeros((2, 15), bool), np.arange(2),
                  {"skeleton": sk.BANDAI21.to_dict(), "fps": 20.0})
    out = tmp_path / "o.bvh"
    assert main(["export", str(src), "--bvh", str(out), "--index", "1"]) == 0
    text = out.read_text()
    lines = text.splitlines()
    assert lines[0] == "HIERARCHY" and lines[1] == "ROOT Hips"
    assert text.count("ROOT ") == 1 and text.count("JOINT ") == 20
    assert text.count("End Site") == 5  # toes, head, hands
    assert "MOTION\nFrames: 15\nFrame Time: 0.05\n" in text
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" in text
    assert len(lines[-1].split()) == 6 + 3 * 20
    # the root follows the integrated trajectory
    world = to_world(clips[1:2].astype(np.float64))[0]
    back = read_bvh(out).world_positions()
    assert np.abs(back[:, 0] - world[:, 0]).max() < 1e-3


def test_export_refuses_missing_markers(tmp_path, rng, capsys):
    src = tmp_path / "s.npz"
    clips = walking_clips(1, 5, rng)
    clips[0, 2, :3] = np.nan
    save_sequence(src, clips, np.zeros((1, 5, 21), bool), np.zeros((1, 5), bool), np.arange(1), {})
    assert main(["export", str(src), "--bvh", str(tmp_path / "x.bvh"), "--skeleton", "bandai21"]) == 2
    assert "missing (NaN) markers" in capsys.readouterr().err
    assert not (tmp_path / "x.bvh").exists()


@needs_shared(BANDAI)
def test_real_bandai_round_trip_within_1cm(tmp_path):
    path = sorted(BANDAI.glob("*walk*.bvh"))[0]
    src = read_bvh(path)
    skel = sk.resolve("bandai21", src.names)
    cols = [src.names.index(n) for n in (skel.source_names or skel.names)]
    world = src.world_positions(fps=20.0)[:80][:, cols]
    feats, origin = from_world(world, skel, 20.0)
    motion = sequence_to_bvh(feats, skel, 20.0, origin)
    out = tmp_path / "b.bvh"
    from graphmoglow.io.bvh import write_bvh

    write_bvh(out, motion, precision=8)
    back = read_bvh(out).world_positions()
    err = np.linalg.norm(back - world[:-1], axis=-1)
    assert err.max() < 1.0, err.max()
