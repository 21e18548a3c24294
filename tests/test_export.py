"""Tests for graphmoglow.export: BVH written from positions reads back within 1 cm (project reader) and
within 0.5 cm through an independent parser (the `bvh` package) and FK written here."""

from __future__ import annotations

import json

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


# --- the exported file read by an independent reader (the `bvh` package, 20tab) -----------------


def _axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """(T, 3, 3) right-handed rotations about x, y or z by `degrees` (T,)."""
    a = np.radians(degrees)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    rows = {"X": [[o, z, z], [z, c, -s], [z, s, c]],
            "Y": [[c, z, s], [z, o, z], [-s, z, c]],
            "Z": [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return np.moveaxis(np.array(rows), -1, 0)


def _independent_fk(mocap) -> tuple[list[str], np.ndarray]:
    """Joint names and world positions (T, J, 3) of a parsed file: each joint's local
    rotation is the product of its rotation channels in the order the file lists them
    (BVH's convention, as Blender reads it); position channels replace the root's offset."""
    names = mocap.get_joints_names()
    t_len = len(mocap.frames)
    glob: dict[str, np.ndarray] = {}
    pos: dict[str, np.ndarray] = {}
    for name in names:  # parents come before their children in the file
        channels = mocap.joint_channels(name)
        values = np.array(mocap.frames_joint_channels(name, channels), dtype=np.float64).reshape(t_len, len(channels))
        rot = np.broadcast_to(np.eye(3), (t_len, 3, 3))
        for k, ch in enumerate(channels):
            if ch.endswith("rotation"):
                rot = rot @ _axis_rotation(ch[0], values[:, k])
        parent = mocap.joint_parent(name)
        offset = np.array(mocap.joint_offset(name))
        if parent is None:
            translation = [values[:, channels.index(f"{a}position")] for a in "XYZ"]
            pos[name] = np.stack(translation, axis=-1) if "Xposition" in channels else np.broadcast_to(offset, (t_len, 3))
            glob[name] = rot
        else:
            pos[name] = pos[parent.name] + glob[parent.name] @ offset
            glob[name] = glob[parent.name] @ rot
    return names, np.stack([pos[n] for n in names], axis=1)


def test_exported_real_clips_read_by_an_independent_parser(bandai_prepared, tmp_path, capsys):
    """Real Bandai test windows through `graphmoglow export`, parsed by the `bvh` package and
    posed by the FK above: names, hierarchy, channels, frame time, End Sites, positions < 0.5 cm."""
    from bvh import Bvh

    meta = json.loads((bandai_prepared / "meta.json").read_text())
    skel = sk.Skeleton.from_dict(meta["skeleton"])
    with np.load(bandai_prepared / "test.npz") as z:
        windows = z["clips"]
    for i in np.linspace(0, len(windows) - 1, 3).round().astype(int):
        out = tmp_path / f"w{i}.bvh"
        assert main(["export", str(bandai_prepared / "test.npz"), "--bvh", str(out), "--index", str(i)]) == 0
        mocap = Bvh(out.read_text())
        names = mocap.get_joints_names()
        assert names == list(skel.names)
        assert [mocap.joint_parent_index(n) for n in names] == list(skel.parents)
        assert mocap.joint_channels(names[0]) == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
        assert all(mocap.joint_channels(n) == ["Zrotation", "Xrotation", "Yrotation"] for n in names[1:])
        assert mocap.frame_time == pytest.approx(1.0 / meta["fps"]) and mocap.nframes == len(mocap.frames) == windows.shape[1]
        leaves = [n for j, n in enumerate(names) if j not in skel.parents]
        for leaf in leaves:  # importers need a non-zero tail on every chain's end
            site = next(mocap.get_joint(leaf).filter("End"))
            assert np.linalg.norm([float(v) for v in site["OFFSET"]]) > 0.1
        _, fk = _independent_fk(mocap)
        source = to_world(windows[i : i + 1].astype(np.float64))[0]
        err = np.linalg.norm(fk - source, axis=-1)
        assert err.max() < 0.5, (i, err.max())
    capsys.readouterr()
