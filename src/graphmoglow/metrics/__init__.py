"""Evaluation metrics for generated and reconstructed motion (Section IV-C of the paper and beyond).

* `footsteps`: MoGlow's footstep analysis (raw and jitter-robust) and foot skating.
* `bones`: bone-length RMSE and standard deviation over time.
* `errors`: hidden-marker error, diversity of samples from one seed, test-set NLL.

All functions take feature clips in the package's layout (see `graphmoglow.features`), numpy
arrays in cm, and return plain floats / dicts ready for JSON.  `graphmoglow.evaluate` puts them
together into one report per sequence file.
"""

from .bones import bone_analysis, bone_lengths, reference_lengths
from .errors import diversity, hidden_marker_error, dataset_nll
from .footsteps import (
    DEFAULT_V_TOLS,
    FootstepResult,
    foot_skating,
    footstep_analysis,
    footsteps_both,
    heel_speed,
)

__all__ = [
    "DEFAULT_V_TOLS",
    "FootstepResult",
    "bone_analysis",
    "bone_lengths",
    "diversity",
    "foot_skating",
    "footstep_analysis",
    "footsteps_both",
    "heel_speed",
    "hidden_marker_error",
    "reference_lengths",
    "dataset_nll",
]
