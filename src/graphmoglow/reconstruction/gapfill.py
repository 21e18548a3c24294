"""The `gap` procedure: fill hidden markers with a `gapflow.GapFlow`, reading both sides of every gap.

The fill of a hidden coordinate is the mean of `samples` draws of the GapFlow given the observed
take (the estimate of the posterior mean, which is what the hidden-marker error rewards); the
draws' RMS distance from that mean per joint and frame is returned as the fill's spread (cm), an
uncertainty a user can read.  Observed values are returned bit-identical.  A take is filled in
pieces of `chunk_frames` whose margins exceed the model's receptive field, and the latents of a
take are drawn at once from a seeded CPU generator, so the result does not depend on the
chunking (up to float rounding) or the device.

Where it sits: one of the procedures of `reconstruction.engine`, beside `sequential` (fill,
paper) and `map_optimise` (map).
"""

from __future__ import annotations

import numpy as np
import torch


def gap_fill(model, clips: np.ndarray, hidden: np.ndarray, samples: int = 16, seed: int = 0,
             temperature: float = 1.0, bones: bool | None = None, estimate: str | None = None,
             chunk_frames: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """(filled (N, T, D) float32 cm, spread (N, T, M) float32 cm, 0 where observed) for takes
    `clips` (N, T, D) and `hidden` (N, T, M) (True = hidden; hidden values may be NaN).
    `temperature` scales the latents (0: the one fill of z = 0); `bones`: fit the filled
    joints to the take's bone lengths afterwards (`bone_fit.fit_bones`; None: `chosen.GAP_BONE_FIT`).
    `estimate`: ``draws`` (the mean of the draws) or ``head`` (the model's mean head; the spread is
    still the draws' around it); None: `chosen.GAP_ESTIMATE` where the model has a head."""
    from .chosen import GAP_BONE_FIT, GAP_ESTIMATE

    bones = GAP_BONE_FIT if bones is None else bones
    if estimate is None:
        estimate = GAP_ESTIMATE if getattr(model, "head", None) is not None else "draws"
    if estimate not in ("draws", "head"):
        raise ValueError(f"estimate must be draws or head, not {estimate!r}")
    clips = np.asarray(clips, dtype=np.float32)
    hidden = np.asarray(hidden, dtype=bool)
    out = clips.copy()
    spread = np.zeros(hidden.shape, dtype=np.float32)
    device = model.mean.device
    gen = torch.Generator().manual_seed(int(seed))
    margin = model.receptive_field + 1
    n_take, t_len = hidden.shape[:2]
    step = max(1, chunk_frames - 2 * margin)
    p = model.pose_dim
    for i in range(n_take):
        frames = hidden[i].any(-1)
        if not frames.any():
            continue
        z = torch.randn((samples, int(frames.sum()), p), generator=gen) * temperature
        offset = np.concatenate([[0], np.cumsum(frames)])
        for a in range(0, t_len, step):
            b = min(t_len, a + step)
            if not frames[a:b].any():
                continue
            lo, hi = max(0, a - margin), min(t_len, b + margin)
            inner = slice(a - lo, b - lo)
            draw = np.zeros((1, hi - lo), dtype=bool)
            draw[0, inner] = True  # the margins only condition; [a, b) is drawn here
            draws = model.sample_hidden(torch.from_numpy(np.nan_to_num(clips[i : i + 1, lo:hi])).to(device),
                                        torch.from_numpy(hidden[i : i + 1, lo:hi]).to(device), samples,
                                        z=z[:, offset[a] : offset[b]],
                                        frames=torch.from_numpy(draw).to(device)).cpu().numpy()[:, 0, inner, :p]
            if estimate == "head":
                mean = model.predict_mean(torch.from_numpy(np.nan_to_num(clips[i : i + 1, lo:hi])).to(device),
                                          torch.from_numpy(hidden[i : i + 1, lo:hi]).to(device)).cpu().numpy()[0, inner, :p]
            else:
                mean = draws.mean(0)
            h3 = np.repeat(hidden[i, a:b], 3, axis=-1)
            seg = out[i, a:b, :p]
            seg[h3] = mean[h3]
            dev = (draws - mean[None]).reshape(samples, b - a, -1, 3)
            spread[i, a:b] = np.where(hidden[i, a:b], np.sqrt((dev ** 2).sum(-1).mean(0)), 0.0)
    if bones:
        from .bone_fit import fit_bones

        out = fit_bones(out, hidden, model.skeleton)
    return out, spread
