"""Non-learned baselines for filling hidden markers (numpy/scipy only).

The reconstruction tables compare the flows with these (`reproduce`, the gap table; same masks)::

    filler = make_filler("st_gaussian").fit(train, val, val_mask)  # (..., T, D) or [(T_i, D)] clips
    filled = filler.fill(clips, mask)               # (N, T, D), mask (N, T, M) True = hidden

Only hidden pose entries change; observed values and controls come back bit-identical.  Hidden
entries may hold anything, NaN included: they are never read.  All in the root frame, cm.

* ``mean``: the training mean pose (the floor any method must beat).
* ``linear`` / ``cubic``: interpolation over time of each joint coordinate between the frames
  where that joint is observed (``cubic``: scipy's not-a-knot spline); at the ends of a sequence
  we *hold the nearest observed value*; a joint hidden in every frame gets the training mean
  pose if the filler was fitted, else an error.
* ``pca``: gap filling from inter-marker correlations (Gloersen & Federolf 2016): k principal
  components of the training poses fitted by least squares to a frame's observed coordinates,
  the hidden ones read off (default k: 99.9 % of the variance).  Their method also normalises
  and iterates on the gappy recording itself; we fit on separate clean training poses.
* ``gaussian``: the conditional Gaussian (best linear predictor from the training mean and
  covariance): ``x_h = mu_h + S_ho (S_oo + r I)^-1 (x_o - mu_o)``, r = 1e-6 of the mean
  variance because some root-local coordinates are (near) constant.

The methods that see time use a *window*, frames t-h..t+h (h = ``half_width``): the mean and
covariance of its *stacked vector* ((2h+1)·3M coordinates, frame offset major) come from every
training frame whose window lies inside its sequence; near a sequence end the window shrinks
to the frames that exist (the marginal).  ``pca`` and ``gaussian`` are their h = 0 cases.

* ``st_gaussian``: spatio-temporal conditional Gaussian: frame t's hidden coordinates are the
  conditional mean given every observed coordinate of its window, the formula above with r =
  ``ridge_cm2`` (cm^2), computed from the precision ``P = (S + r I)^-1`` as ``x_u = mu_u -
  P_uu^-1 P_uo (x_o - mu_o)`` over the unobserved set u (the same numbers; the solve has the
  size of the hidden entries; below r ~ 1e-6 cm^2 it loses digits).
* ``joint_gaussian``: every hidden coordinate of a take at once: the mode of the product of the
  ``st_gaussian`` window densities over the take (`GaussianField`), one sparse solve per take;
  neighbouring hidden frames inform each other, so observed frames beyond a window reach into
  a gap.  Defaults: `reconstruction.chosen.BASELINE_PARAMS`.
* ``style_gaussian``: a mixture of joint Gaussians, one of every training clip and one per style
  (clips named alike; `fit` takes the clip names): each take is filled by the style under which
  its observed coordinates are most likely by a margin, else by the joint Gaussian of every clip.
* ``td_pca``: ``pca`` on time-delay embedded frames (the stacked vectors): k components fitted
  to the window's observed coordinates, frame t's hidden ones read off.  This closed form is
  the fixed point of Gloersen & Federolf's iteration (fill, project, refill) for one window.

Parameters left None are chosen on validation data when ``fit`` gets it (lowest hidden-marker
error, `metrics.errors.hidden_marker_error`, over a grid), else take the class default.  Frames
are grouped by window pattern (observed / hidden / outside per offset and joint): one small
solve per distinct pattern, not per frame.

One file per family: `base` (the `Filler` contract, ``mean``), `interpolation`, `pca`
(``pca``, ``td_pca``), `gaussians` (``gaussian``, ``st_gaussian``), `joint_gaussian`, `mixture`
(``style_gaussian``); `window`
(what the windowed ones share) and `precision` (the precision types `map` reads).  A fill's
precision comes back as a value: ``filled, precision = filler.fill_as(clips, mask, "frame" | "take")``.
"""

from __future__ import annotations

from ...errors import GraphMoGlowError
from .base import PRECISIONS, Filler, MeanPoseFiller
from .gaussians import RIDGES_CM2, ConditionalGaussianFiller, SpatioTemporalGaussianFiller
from .interpolation import InterpolationFiller
from .joint_gaussian import JointGaussianFiller
from .mixture import STYLE_PATTERN, StyleGaussianFiller, clip_groups
from .pca import PCA_KS, TD_PCA_KS, PCAFiller, TimeDelayPCAFiller
from .practice import PatternFiller, QuinticSplineFiller, RigidBodyFiller
from .precision import FramePrecision, GaussianField, TakePrecision
from .window import HALF_WIDTHS

BASELINES = ("mean", "linear", "cubic", "pca", "gaussian", "st_gaussian", "joint_gaussian", "td_pca",
             "quintic", "pattern", "rigid", "style_gaussian")

_CLASSES = {"mean": MeanPoseFiller, "pca": PCAFiller, "gaussian": ConditionalGaussianFiller,
            "st_gaussian": SpatioTemporalGaussianFiller, "joint_gaussian": JointGaussianFiller,
            "td_pca": TimeDelayPCAFiller, "style_gaussian": StyleGaussianFiller,
            "quintic": QuinticSplineFiller, "pattern": PatternFiller, "rigid": RigidBodyFiller}


def make_filler(name: str, **kwargs) -> Filler:
    """A baseline by name (`BASELINES`); keyword arguments go to its constructor."""
    if name in ("linear", "cubic"):
        return InterpolationFiller(name)
    if name not in _CLASSES:
        raise GraphMoGlowError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
    return _CLASSES[name](**kwargs)


__all__ = ["BASELINES", "HALF_WIDTHS", "PCA_KS", "PRECISIONS", "RIDGES_CM2", "STYLE_PATTERN", "TD_PCA_KS", "ConditionalGaussianFiller",
           "Filler", "FramePrecision", "GaussianField", "InterpolationFiller", "JointGaussianFiller", "MeanPoseFiller",
           "PCAFiller", "PatternFiller", "QuinticSplineFiller", "RigidBodyFiller", "SpatioTemporalGaussianFiller",
           "StyleGaussianFiller", "TakePrecision", "TimeDelayPCAFiller", "clip_groups", "make_filler"]
