"""Footstep analysis (MoGlow's foot-sliding measure) and foot skating, on feature clips.

Part of `graphmoglow.metrics`; `graphmoglow.evaluate` calls it for generated motion, for the
ground truth and for the reconstruction baselines alike.

Definitions (all in world space, cm, seconds):

* World positions come from `features.to_world`, i.e. the root trajectory is integrated from
  the control channels.  Horizontal speeds do not depend on the starting position or heading,
  so no ``origin`` is needed.
* Heel speed: for every heel joint (``skeleton.heels``) and every pair of consecutive frames
  (t, t+1), the horizontal (x/z) displacement times fps, in cm/s.  A clip of T frames gives
  T - 1 speed samples per heel; a step of n samples lasts n / fps seconds (the time between
  its first and last still frame).
* Footstep, ``"moglow"`` definition (the paper's, after MoGlow): a maximal run of speed samples
  strictly below the tolerance ``v_tol``.  Footsteps are counted per heel and summed, per
  sequence; the curve is the *mean count per sequence* for every tolerance of a sweep
  (0..300 cm/s by 1 cm/s by default).  ``f_est`` is the maximum of that mean curve (not the mean
  of per-sequence maxima).  ``v_tol_95`` is the first tolerance whose mean count reaches 95 % of
  the maximum.  Step durations are those of all runs (every sequence, every heel) at
  ``v_tol_95``; we report their mean and (population) standard deviation.
* Footstep, ``"robust"`` definition (ours): the raw definition counts a stance twice when the
  heel speed wobbles above a low tolerance for a single sample in the middle of it (capture
  jitter of a few cm/s does exactly this, and half a centimetre of noise doubles the peak count
  on real data).  The robust variant first *closes* gaps of at most ``max_gap`` samples (default
  1) between two runs, then drops runs shorter than ``min_samples`` samples (default 2, 0.1 s at
  20 fps -- shorter than any real stance, even when running, yet a single slow swing sample
  would otherwise count as a step).  Everything else (curve, f_est, v_tol_95, durations) is as
  above.  Closing a one-sample gap can merge two real steps only when the swing between them
  lasts a single sample above v_tol, which happens at tolerances past the curve's peak anyway.
* Foot skating: a heel is in contact over the interval (t, t+1) when its height (y) at both
  frames is below the sequence's lowest heel height (over all heels and frames) plus
  ``contact_cm`` (default 1 cm).  We report the mean and median horizontal heel speed over
  contact intervals (cm/s) and the fraction of contact intervals whose speed exceeds
  ``slide_cm_s`` (default 20 cm/s, i.e. 1 cm per frame at 20 fps, above the stance jitter of
  good capture).  The heel joint (the ankle on Bandai) passes close to its lowest height at
  heel strike while still moving, so even real motion is not free of "skating" by this
  measure: on the Bandai test set (51 clips, first 100 frames) the ground truth gives a mean
  of 22.8 cm/s (median 4.5) with 21 % of contact intervals above 20 cm/s at 1 cm, and 49 cm/s
  (35 %) at 3 cm.  Compare models with the ground-truth row, not with zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from ..errors import GraphMoGlowError
from ..features import to_world
from ..skeleton import Skeleton

#: Default tolerance sweep in cm/s: 0, 1, ..., 300.
DEFAULT_V_TOLS = np.arange(0.0, 301.0, 1.0)

DEFINITIONS = ("moglow", "robust")


def _as_sequences(clips: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    """A (N, T, D) array or a list of (T_i, D) arrays -> list of 2-D arrays."""
    if isinstance(clips, np.ndarray):
        if clips.ndim == 2:
            return [clips]
        if clips.ndim != 3:
            raise GraphMoGlowError(f"expected clips of shape (N, T, D), got {clips.shape}")
        return list(clips)
    seqs = [np.asarray(c) for c in clips]
    if any(c.ndim != 2 for c in seqs):
        raise GraphMoGlowError("every sequence must be a (T, D) array")
    return seqs


def heel_speed(clip: np.ndarray, skeleton: Skeleton, fps: float) -> np.ndarray:
    """Horizontal heel speed (T - 1, H) in cm/s of one feature clip (T, D), in world space."""
    world = to_world(clip[None])[0]  # (T, M, 3)
    heels = world[:, list(skeleton.heels)][:, :, [0, 2]]  # (T, H, 2): x, z
    return np.linalg.norm(np.diff(heels, axis=0), axis=-1) * float(fps)


def _close_gaps(below: np.ndarray, max_gap: int) -> np.ndarray:
    """Set False runs of length <= max_gap that have True on both sides to True (axis 0)."""
    if max_gap <= 0 or below.shape[0] < 3:
        return below
    n = below.shape[0]
    t = np.arange(n).reshape((n,) + (1,) * (below.ndim - 1))
    prev_true = np.maximum.accumulate(np.where(below, t, -1), axis=0)
    next_true = np.flip(np.minimum.accumulate(np.flip(np.where(below, t, n), axis=0), axis=0), axis=0)
    gap = next_true - prev_true - 1  # length of the False run containing t (if bounded)
    fill = ~below & (prev_true >= 0) & (next_true < n) & (gap <= max_gap)
    return below | fill


def _run_ends(below: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run length ending at each sample (axis 0) and where runs end (both shaped like `below`)."""
    n = below.shape[0]
    t = np.arange(n).reshape((n,) + (1,) * (below.ndim - 1))
    last_false = np.maximum.accumulate(np.where(below, -1, t), axis=0)
    length = t - last_false
    nxt = np.concatenate([below[1:], np.zeros_like(below[:1])], axis=0)
    return length, below & ~nxt


def runs_below(speed: np.ndarray, v_tols: np.ndarray, min_samples: int = 1, max_gap: int = 0):
    """Number of footstep runs (summed over heels) of one heel-speed array (S, H), per tolerance.

    A run counts where it ends, if it is at least `min_samples` long after gaps of at most
    `max_gap` samples were closed.  Vectorised over tolerances: returns (V,) integers.
    """
    below = speed[..., None] < np.asarray(v_tols)[None, None, :]  # (S, H, V)
    below = _close_gaps(below, max_gap)
    length, ends = _run_ends(below)
    counted = ends & (length >= max(1, min_samples))
    return counted.sum(axis=(0, 1))


def run_lengths(speed: np.ndarray, v_tol: float, min_samples: int = 1, max_gap: int = 0) -> np.ndarray:
    """Lengths in samples of the footstep runs of (S, H) speeds at one tolerance (all heels)."""
    below = _close_gaps(speed < v_tol, max_gap)
    length, ends = _run_ends(below)
    keep = ends & (length >= max(1, min_samples))
    return length[keep]


@dataclass
class FootstepResult:
    """Outcome of one footstep analysis.

    Arguments:
        definition: ``"moglow"`` or ``"robust"``.
        v_tol: the tolerance sweep (cm/s).
        count: mean footstep count per sequence for each tolerance (heels summed).
        f_est: maximum of `count`.
        v_tol_95: first tolerance with ``count >= 0.95 * f_est`` (cm/s); None if no step at all.
        step_mean_s, step_std_s: mean and std of step durations (s) at `v_tol_95`.
        n_sequences: number of sequences analysed.
        parameters: the definition's parameters (min_samples, max_gap).
    """

    definition: str
    v_tol: np.ndarray
    count: np.ndarray
    f_est: float
    v_tol_95: float | None
    step_mean_s: float | None
    step_std_s: float | None
    n_sequences: int
    parameters: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON form (the structure `graphmoglow evaluate` writes)."""
        return {
            "definition": self.definition,
            "f_est": self.f_est,
            "v_tol_95": self.v_tol_95,
            "step_mean_s": self.step_mean_s,
            "step_std_s": self.step_std_s,
            "n_sequences": self.n_sequences,
            "parameters": dict(self.parameters),
            "curve": {"v_tol": [float(v) for v in self.v_tol], "count": [float(c) for c in self.count]},
        }


def footstep_analysis(
    clips: np.ndarray | Sequence[np.ndarray],
    skeleton: Skeleton,
    fps: float,
    definition: str = "moglow",
    v_tols: Iterable[float] | None = None,
    min_samples: int = 2,
    max_gap: int = 1,
    speeds: list[np.ndarray] | None = None,
) -> FootstepResult:
    """Footstep curve, f_est, v_tol^95 and step durations of a set of sequences.

    Arguments:
        clips: (N, T, D) features or a list of (T_i, D) clips.
        skeleton: gives the heels.
        fps: frames per second of the clips.
        definition: ``"moglow"`` (raw runs) or ``"robust"`` (gap closing + minimum length;
            `min_samples` and `max_gap` apply only to it).
        v_tols: tolerance sweep in cm/s, increasing; `DEFAULT_V_TOLS` if None.
        speeds: precomputed `heel_speed` per clip (saves work when both definitions run).
    """
    if definition not in DEFINITIONS:
        raise GraphMoGlowError(f"unknown footstep definition {definition!r}; use one of {DEFINITIONS}")
    if fps <= 0:
        raise GraphMoGlowError(f"fps must be positive, got {fps}")
    v = np.asarray(DEFAULT_V_TOLS if v_tols is None else list(v_tols), dtype=np.float64)
    if v.ndim != 1 or v.size == 0 or np.any(np.diff(v) <= 0):
        raise GraphMoGlowError("the tolerance sweep must be a non-empty increasing list")
    if speeds is None:
        speeds = [heel_speed(c, skeleton, fps) for c in _as_sequences(clips)]
    if not speeds:
        raise GraphMoGlowError("footstep analysis needs at least one sequence")
    k, g = (1, 0) if definition == "moglow" else (int(min_samples), int(max_gap))
    total = np.zeros(v.size)
    for s in speeds:
        total += runs_below(s, v, k, g)
    count = total / len(speeds)
    f_est = float(count.max())
    if f_est <= 0:
        v95 = mean_s = std_s = None
    else:
        i95 = int(np.argmax(count >= 0.95 * f_est))
        v95 = float(v[i95])
        lengths = np.concatenate([run_lengths(s, v95, k, g) for s in speeds]) / float(fps)
        mean_s, std_s = float(lengths.mean()), float(lengths.std())
    return FootstepResult(
        definition=definition,
        v_tol=v,
        count=count,
        f_est=f_est,
        v_tol_95=v95,
        step_mean_s=mean_s,
        step_std_s=std_s,
        n_sequences=len(speeds),
        parameters={"min_samples": k, "max_gap": g},
    )


def footsteps_both(
    clips: np.ndarray | Sequence[np.ndarray], skeleton: Skeleton, fps: float, **kwargs
) -> dict[str, FootstepResult]:
    """Both definitions on the same sequences (heel speeds computed once)."""
    speeds = [heel_speed(c, skeleton, fps) for c in _as_sequences(clips)]
    return {d: footstep_analysis(clips, skeleton, fps, definition=d, speeds=speeds, **kwargs) for d in DEFINITIONS}


def foot_skating(
    clips: np.ndarray | Sequence[np.ndarray],
    skeleton: Skeleton,
    fps: float,
    contact_cm: float = 1.0,
    slide_cm_s: float = 20.0,
) -> dict:
    """Heel speed while in contact with the ground (see the module docstring).

    Returns ``{"mean_speed_cm_s", "median_speed_cm_s", "sliding_fraction", "contact_fraction",
    "contact_cm", "slide_cm_s"}``; speeds and sliding fraction are None without any contact.
    """
    speeds, contact_all = [], []
    for clip in _as_sequences(clips):
        world = to_world(clip[None])[0][:, list(skeleton.heels)]  # (T, H, 3)
        height = world[..., 1]
        low = height < height.min() + contact_cm
        contact = low[1:] & low[:-1]  # (T-1, H)
        speed = np.linalg.norm(np.diff(world[..., [0, 2]], axis=0), axis=-1) * float(fps)
        speeds.append(speed[contact])
        contact_all.append(contact.ravel())
    in_contact = np.concatenate(speeds) if speeds else np.zeros(0)
    frac_contact = float(np.concatenate(contact_all).mean()) if contact_all else 0.0
    return {
        "mean_speed_cm_s": float(in_contact.mean()) if in_contact.size else None,
        "median_speed_cm_s": float(np.median(in_contact)) if in_contact.size else None,
        "sliding_fraction": float((in_contact > slide_cm_s).mean()) if in_contact.size else None,
        "contact_fraction": frac_contact,
        "contact_cm": float(contact_cm),
        "slide_cm_s": float(slide_cm_s),
    }
