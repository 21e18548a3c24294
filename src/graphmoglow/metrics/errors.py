"""Beyond-paper metrics: hidden-marker error, sample diversity and test-set likelihood.

Part of `graphmoglow.metrics`; used by `graphmoglow.evaluate` and the report.  (Named after
what it measures -- errors of poses -- not to be confused with `graphmoglow.errors`, the
exception types.)

Definitions (cm, root-local frame: the pose channels as they are):

* Hidden-marker error: the mean, over every (sequence, frame, joint) entry that the mask marks
  as hidden, of the Euclidean distance between the filled-in joint and the ground truth.  Bone
  lengths can be perfect for a wrong pose; this measures the pose itself.  Also broken down
  per joint (joints never hidden get None).
* Diversity: for every group of samples sharing a ``seed_index`` (at least two), the mean over
  all pairs of samples of their mean per-joint distance over the generated frames; the result
  is the mean over groups.
* Test-set NLL: ``-mean(model.log_prob(clips))`` (the model's log-likelihood of every pose frame
  after its history, in the data's cm space, see docs/FORMATS.md), in nats per pose dimension
  and in bits per frame.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ..errors import GraphMoGlowError
from ..features import split
from ..skeleton import Skeleton


def _check_same(a: np.ndarray, b: np.ndarray, what: str) -> None:
    if a.shape != b.shape:
        raise GraphMoGlowError(f"{what}: shapes differ, {a.shape} vs {b.shape}")


def hidden_marker_error(
    predicted: np.ndarray, truth: np.ndarray, mask: np.ndarray, skeleton: Skeleton | None = None
) -> dict:
    """Mean per-joint position error (cm) of the hidden entries; see the module docstring.

    Arguments:
        predicted, truth: (N, T, D) feature clips.
        mask: (N, T, M) bool, True where the marker was hidden.
        skeleton: names the per-joint breakdown (indices as strings without it).

    Returns ``{"mean_cm", "per_joint_cm", "n_entries"}``; ``mean_cm`` is None if nothing was hidden.
    """
    predicted, truth = np.asarray(predicted), np.asarray(truth)
    _check_same(predicted, truth, "hidden-marker error")
    p, _ = split(predicted.astype(np.float64))
    t, _ = split(truth.astype(np.float64))
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != p.shape[:-1]:
        raise GraphMoGlowError(f"hidden-marker error: mask has shape {mask.shape}, expected {p.shape[:-1]}")
    dist = np.linalg.norm(p - t, axis=-1)  # (N, T, M)
    names = skeleton.names if skeleton is not None else [str(j) for j in range(p.shape[-2])]
    per_joint = {}
    for j, name in enumerate(names):
        sel = mask[..., j]
        per_joint[name] = float(dist[..., j][sel].mean()) if sel.any() else None
    n = int(mask.sum())
    return {"mean_cm": float(dist[mask].mean()) if n else None, "per_joint_cm": per_joint, "n_entries": n}


def diversity(clips: np.ndarray, seed_index: np.ndarray, generated: np.ndarray | None = None) -> dict:
    """Average pairwise distance (cm per joint per frame) between samples of the same seed.

    Arguments:
        clips: (N, T, D) features.
        seed_index: (N,) which seed each sample grew from.
        generated: (N, T) bool, the frames to compare (all frames if None).  Samples of a group
            are compared on the frames generated in both.

    Returns ``{"mean_pairwise_cm", "n_groups", "n_pairs"}``; the mean is None without any group
    of two or more samples.
    """
    clips = np.asarray(clips)
    pose, _ = split(clips.astype(np.float64))
    seed_index = np.asarray(seed_index)
    if seed_index.shape != (clips.shape[0],):
        raise GraphMoGlowError(f"seed_index has shape {seed_index.shape}, expected ({clips.shape[0]},)")
    gen = np.ones(clips.shape[:2], bool) if generated is None else np.asarray(generated, dtype=bool)
    if gen.shape != clips.shape[:2]:
        raise GraphMoGlowError(f"generated has shape {gen.shape}, expected {clips.shape[:2]}")
    group_means, n_pairs = [], 0
    for s in np.unique(seed_index):
        idx = np.flatnonzero(seed_index == s)
        pair_d = []
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                frames = gen[idx[a]] & gen[idx[b]]
                if frames.any():
                    d = np.linalg.norm(pose[idx[a], frames] - pose[idx[b], frames], axis=-1)
                    pair_d.append(d.mean())
        if pair_d:
            group_means.append(np.mean(pair_d))
            n_pairs += len(pair_d)
    return {
        "mean_pairwise_cm": float(np.mean(group_means)) if group_means else None,
        "n_groups": len(group_means),
        "n_pairs": n_pairs,
    }


def dataset_nll(model: Any, clips: np.ndarray | Sequence[np.ndarray], batch_size: int = 64, device: Any = None) -> dict:
    """Negative log-likelihood of test clips under a trained flow (the model API in docs/FORMATS.md).

    Arguments:
        model: anything with ``history`` and ``log_prob(clips (B, T, D)) -> (B, T - H)`` (torch).
        clips: (N, T, D) windows, or a list of clips (scored one by one; each must be longer
            than the history).
        batch_size: windows per call.
        device: where the batches go (default: the device of the model's ``mean`` buffer, else
            the CPU); they are built in that buffer's dtype (float32 without one), so a
            float64 model scores float64 clips.

    Returns ``{"nats_per_dim", "nats_per_frame", "bits_per_frame", "n_frames"}``; dimensions are
    pose channels.  Eval mode (no dropout), no gradients; also the trainer's validation NLL.
    """
    import torch  # only here: the rest of the metrics need numpy alone

    if isinstance(clips, np.ndarray) and clips.ndim == 3:
        batches = [clips[i : i + batch_size] for i in range(0, len(clips), batch_size)]
    else:
        batches = [np.asarray(c)[None] for c in clips]
    if not batches:
        raise GraphMoGlowError("test NLL needs at least one clip")
    total, frames, pose_dim = 0.0, 0, None
    ref = getattr(model, "mean", None)
    dtype = ref.dtype if isinstance(ref, torch.Tensor) else torch.float32
    if device is None and isinstance(ref, torch.Tensor):
        device = ref.device
    was_training = getattr(model, "training", False)
    if hasattr(model, "eval"):
        model.eval()
    try:
        with torch.no_grad():
            for b in batches:
                if b.shape[1] <= model.history:
                    raise GraphMoGlowError(
                        f"test NLL: a clip of {b.shape[1]} frames is not longer than the history ({model.history})"
                    )
                pose_dim = b.shape[-1] - 3
                logp = model.log_prob(torch.as_tensor(np.asarray(b), device=device, dtype=dtype))
                total += float(logp.double().sum())
                frames += int(logp.numel())
    finally:
        if was_training and hasattr(model, "train"):
            model.train()
    nll_frame = -total / frames
    return {"nats_per_dim": nll_frame / pose_dim, "nats_per_frame": nll_frame,
            "bits_per_frame": nll_frame / math.log(2), "n_frames": frames}
