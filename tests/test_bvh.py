"""BVH reading, writing, forward kinematics and resampling (graphmoglow.io.bvh)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import BANDAI, needs_shared
from graphmoglow.errors import InputFileError
from graphmoglow.io.bvh import (
    CMU_UNIT_CM,
    format_bvh,
    guess_scale_to_cm,
    parse_bvh,
    read_bvh,
    resample_times,
    write_bvh,
)
from bvh_fixtures import walker

# Root: 6 channels, rotation order Z then X (intrinsic); child "b" has only a Y position
# channel (replacing the OFFSET's y) and one rotation; "c" has no channels; End Site on c.
SMALL = """HIERARCHY
ROOT a
{
  OFFSET 100 200 300
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT b
  {
    OFFSET 0 1 0
    CHANNELS 2 Yposition Xrotation
    JOINT c
    {
      OFFSET 0 0 2
      End Site
      {
        OFFSET 0 0 1
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.05
1 2 3 90 90 0 1 0
0 0 0 0 0 0 5 90
"""


def test_parse_structure_and_raw_values():
    m = parse_bvh(SMALL, "small.bvh")
    assert m.names == ("a", "b", "c") and m.parents == (-1, 0, 1)
    assert m.channels[1] == ("Yposition", "Xrotation") and m.channels[2] == ()
    np.testing.assert_array_equal(m.end_sites[2], [0, 0, 1])
    assert m.fps == pytest.approx(20.0)
    raw = [[float(v) for v in line.split()] for line in SMALL.strip().splitlines()[-2:]]
    np.testing.assert_array_equal(m.values, raw)


def test_fk_hand_computed():
    w = parse_bvh(SMALL).world_positions()
    # Frame 0: root at (1, 2, 3) (position channels replace the OFFSET 100 200 300).
    # R_root = Rz(90) @ Rx(90) (intrinsic, listed order).  b's translation = (0, 1, 0) with y
    # replaced by its channel (1): Rx(90) (0,1,0) = (0,0,1); Rz(90) (0,0,1) = (0,0,1).
    np.testing.assert_allclose(w[0, 0], [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(w[0, 1], [1, 2, 4], atol=1e-12)
    # c = b + R_root @ Rx_b(0) @ (0,0,2): Rx(90)(0,0,2) = (0,-2,0); Rz(90)(0,-2,0) = (2,0,0).
    np.testing.assert_allclose(w[0, 2], [3, 2, 4], atol=1e-12)
    # Frame 1: root at origin, no rotation; b at (0, 5, 0); b rotated by Rx(90): c = b + (0,-2,0).
    np.testing.assert_allclose(w[1, 1], [0, 5, 0], atol=1e-12)
    np.testing.assert_allclose(w[1, 2], [0, 3, 0], atol=1e-12)


def test_rotation_order_matters():
    # The same angles in the opposite order give a different (extrinsic-equivalent) pose.
    swapped = SMALL.replace("Zrotation Xrotation Yrotation", "Xrotation Zrotation Yrotation")
    swapped = swapped.replace("1 2 3 90 90 0 1 0", "1 2 3 90 90 0 1 0")
    a = parse_bvh(SMALL).world_positions()[0, 1]
    b = parse_bvh(swapped).world_positions()[0, 1]
    # Rx(90) @ Rz(90) (0,1,0) = Rx(90) (-1,0,0) = (-1,0,0)
    np.testing.assert_allclose(b, [0, 2, 3], atol=1e-12)
    assert np.abs(a - b).max() > 0.5


def test_write_read_roundtrip(tmp_path):
    m = walker(frames=37)
    path = tmp_path / "w.bvh"
    write_bvh(path, m)
    r = read_bvh(path)
    assert r.names == m.names and r.parents == m.parents and r.channels == m.channels
    np.testing.assert_array_equal(r.offsets, m.offsets)
    np.testing.assert_array_equal(r.values, m.values)
    assert r.frame_time == m.frame_time
    assert set(r.end_sites) == set(m.end_sites)
    for k in m.end_sites:
        np.testing.assert_array_equal(r.end_sites[k], m.end_sites[k])
    assert format_bvh(r) == format_bvh(m)


def test_resample_keeps_bones_and_hits_shared_frames():
    m = walker(frames=61, fps=30.0)
    full = m.world_positions()
    w20 = m.world_positions(fps=20.0)
    assert len(w20) == len(resample_times(61, 30.0, 20.0)) == 41
    # Output frame 2k is source frame 3k: identical there.
    np.testing.assert_allclose(w20[::2], full[::3], atol=1e-9)
    # Bones (excluding the moving root-to-hips link) keep their rest length on in-between frames.
    bones = [(p, c) for c, p in enumerate(m.parents) if p > 0]
    rest = np.array([np.linalg.norm(m.offsets[c]) for _, c in bones])
    length = np.linalg.norm(w20[:, [c for _, c in bones]] - w20[:, [p for p, _ in bones]], axis=-1)
    np.testing.assert_allclose(length, np.broadcast_to(rest, length.shape), atol=1e-9)
    # Linear interpolation of positions would not: the check above is not vacuous.
    lin = 0.5 * (full[1:-1:3] + full[2::3])
    lin_len = np.linalg.norm(lin[:, [c for _, c in bones]] - lin[:, [p for p, _ in bones]], axis=-1)
    assert np.abs(lin_len - rest).max() > 1e-3


def _lines(text: str) -> list[str]:
    return text.splitlines()


@pytest.mark.parametrize(
    "mutate, message, line",
    [
        (lambda t: t.replace("HIERARCHY\n", ""), "missing HIERARCHY", 1),
        (lambda t: "\n".join(_lines(t)[:-1]) + "\n", "truncated MOTION block", 23),
        (lambda t: t.replace("0 0 0 0 0 0 5 90", "0 0 0 0 0 0 5"), "has 7 values, expected 8", 24),
        (lambda t: t.replace("0 0 0 0 0 0 5 90", "0 0 0 0 0 zero 5 90"), "non-numeric value 'zero'", 24),
        (lambda t: t.replace("1 2 3 90 90 0 1 0", "1 2 nan 90 90 0 1 0"), "'nan' is not finite", 23),
        (lambda t: t.replace("1 2 3 90 90 0 1 0", "1 2 3 90 inf 0 1 0"), "'inf' is not finite", 23),
        (lambda t: t.replace("Frames: 2", "Frames: 0"), "zero frames", 21),
        (lambda t: t.replace("Yposition Xrotation", "Yposition Wrotation"), "unknown channel 'Wrotation'", 9),
        (lambda t: t.split("MOTION")[0], "missing MOTION", None),
        (lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 x 0"), "OFFSET: 'x' is not a number", 8),
    ],
)
def test_malformed_input_names_file_and_line(mutate, message, line):
    with pytest.raises(InputFileError) as e:
        parse_bvh(mutate(SMALL), "bad.bvh")
    assert message in str(e.value)
    assert str(e.value).startswith("bad.bvh:")
    if line is not None:
        assert e.value.line == line, str(e.value)


def test_guess_scale():
    assert guess_scale_to_cm(13.4) == pytest.approx(CMU_UNIT_CM)
    assert guess_scale_to_cm(80.0) == 1.0


@needs_shared(BANDAI)
def test_real_bandai_file_matches_text_and_bones_are_rigid():
    path = sorted(BANDAI.glob("*.bvh"))[0]
    m = read_bvh(path)
    assert len(m.names) == 22 and all(len(c) == 6 for c in m.channels)
    lines = path.read_text().splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith("Frame Time")) + 1
    np.testing.assert_array_equal(m.values[0], [float(v) for v in lines[start].split()])
    np.testing.assert_array_equal(m.values[-1], [float(v) for v in lines[start + m.n_frames - 1].split()])
    w = m.world_positions(fps=20.0)
    bones = [(p, c) for c, p in enumerate(m.parents) if p > 0]
    length = np.linalg.norm(w[:, [c for _, c in bones]] - w[:, [p for p, _ in bones]], axis=-1)
    assert length.std(axis=0).max() < 1e-9
