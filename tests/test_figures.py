"""`graphmoglow.figures`: the one footstep plotter reads every kind of result it is given."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow import evaluate, figures
from graphmoglow.errors import GraphMoGlowError
from graphmoglow.evaluate import evaluate_sequences
from graphmoglow.figures import _curve_of, plot_footstep_curves
from graphmoglow.skeleton import BANDAI21
from graphmoglow.tables import summarize

from motion_fixtures import walking_clips


@pytest.fixture
def result(rng):
    clips = walking_clips(3, 40, rng)
    return evaluate_sequences(clips, clips, BANDAI21, 20.0)


def test_evaluate_plots_with_the_same_plotter():
    assert evaluate.plot_footstep_curves is figures.plot_footstep_curves


def test_every_result_kind_gives_the_same_curve(result):
    summary = summarize(result)
    for definition in ("moglow", "robust"):
        fs = result["footsteps"] if definition == "moglow" else result["footsteps"]["robust"]
        want_v, want_c = np.asarray(fs["curve"]["v_tol"]), np.asarray(fs["curve"]["count"])
        for res in (result, result["footsteps"], summary):
            v, c, v95 = _curve_of(res, definition)
            np.testing.assert_array_equal(v, want_v)
            np.testing.assert_array_equal(c, want_c)
            assert v95 == fs["v_tol_95"]
    assert not np.array_equal(_curve_of(summary, "moglow")[1], _curve_of(summary, "robust")[1])


def test_plot_footstep_curves_panels_and_errors(result, tmp_path):
    png = tmp_path / "two.png"
    plot_footstep_curves({"GT": summarize(result), "MG": result}, png, ("moglow", "robust"), title="missing: RA",
                         reference="GT")
    assert png.stat().st_size > 1000
    with pytest.raises(GraphMoGlowError, match="no footstep curves"):
        plot_footstep_curves({}, tmp_path / "none.png")
    with pytest.raises(GraphMoGlowError, match="unknown footstep definition"):
        plot_footstep_curves({"MG": result}, tmp_path / "bad.png", "loose")
    with pytest.raises(GraphMoGlowError, match="cannot find a footstep curve"):
        plot_footstep_curves({"MG": {"f_est": 1.0}}, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()
