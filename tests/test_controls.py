"""Tests for graphmoglow.controls: synthetic paths retrace their geometry; CSV parsing."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.controls import make_control, read_control_csv
from graphmoglow.errors import GraphMoGlowError, InputFileError
from graphmoglow.features import integrate_root


def test_straight_speed_in_cm_per_s():
    c = make_control("straight:100", 40, fps=20)
    assert c.shape == (40, 3) and c.dtype == np.float32
    np.testing.assert_allclose(c[:, 1], 5.0, atol=1e-6)
    np.testing.assert_allclose(c[:, [0, 2]], 0.0, atol=1e-6)


def test_circle_closes_on_itself():
    radius, speed, fps = 200.0, 150.0, 20.0
    frames = int(round(2 * np.pi * radius / speed * fps))  # about one lap
    c = make_control(f"circle:{radius}:{speed}", frames, fps)
    pos, theta = integrate_root(c[None].astype(np.float64))
    assert theta[0, -1] == pytest.approx(2 * np.pi, abs=0.05)
    # every point lies on the circle centred at (radius, 0): a left turn
    r = np.linalg.norm(pos[0] - np.array([radius, 0.0]), axis=1)
    np.testing.assert_allclose(r, radius, rtol=1e-3)
    np.testing.assert_allclose(c[:, 2], speed / fps / radius, rtol=1e-3)
    right = make_control("circle:-200", 10, fps)
    assert (right[:, 2] < 0).all()


def test_sine_sways_by_its_amplitude():
    c = make_control("sine:50:2:100", 200, fps=20)
    pos, _ = integrate_root(c[None].astype(np.float64))
    assert abs(pos[0, :, 0].max() - 100) < 1.0 and abs(pos[0, :, 0].min()) < 1e-6
    assert pos[0, -1, 1] == pytest.approx(100 * 199 / 20, rel=1e-3)
    # faces along the path: the sideways step is only the chord of a turning step
    assert np.abs(c[:, 0]).max() < 0.1 * np.abs(c[:, 1]).max()


def test_bad_specs():
    with pytest.raises(GraphMoGlowError, match="expected data, straight"):
        make_control("zigzag", 10, 20)
    with pytest.raises(GraphMoGlowError, match="not a number"):
        make_control("straight:fast", 10, 20)
    with pytest.raises(GraphMoGlowError, match="radius"):
        make_control("circle:0", 10, 20)


def test_csv_with_and_without_header(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("sideways,forward,rotational\n0,5,0.01\n# comment\n\n0.5,6,0\n1,7,-0.1\n")
    c = read_control_csv(p)
    np.testing.assert_allclose(c, [[0, 5, 0.01], [0.5, 6, 0], [1, 7, -0.1]], rtol=1e-6)
    q = tmp_path / "n.csv"
    q.write_text("0,5,0.01\n0,6,0\n")
    assert make_control(str(q), 2, 20).shape == (2, 3)
    with pytest.raises(InputFileError, match=r"n\.csv: has 2 control rows, 5 frames"):
        make_control(str(q), 5, 20)
    bad = tmp_path / "b.csv"
    bad.write_text("a,b,c\n0,5,0\n0,x,0\n")
    with pytest.raises(InputFileError, match=r"b\.csv:3: not a number"):
        read_control_csv(bad)
    cols = tmp_path / "k.csv"
    cols.write_text("0,5\n")
    with pytest.raises(InputFileError, match=r"k\.csv:1: expected 3 columns"):
        read_control_csv(cols)
