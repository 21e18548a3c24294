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


#: takes of up to this many pose coordinates (frames x 3M) get their base by dense solves
DENSE_BASE_MAX = 6000


def base_fill(model, clips: np.ndarray, hidden: np.ndarray) -> np.ndarray | None:
    """The base fill a GapFlow conditions on (``config.base``; None for ``none``): its carried joint
    Gaussian's fill (`JointGaussianFiller.fill_dense` for short takes, the sparse solve else)."""
    if model.config.base == "none":
        return None
    filler = getattr(model, "base_filler", None)
    if filler is None:
        raise ValueError(f"this GapFlow's base ({model.config.base}) was not loaded with it")
    if clips.shape[1] * model.pose_dim <= DENSE_BASE_MAX:
        return filler.fill_dense(np.nan_to_num(clips), hidden).astype(np.float32)
    return filler.fill(np.nan_to_num(clips), hidden).astype(np.float32)


def gap_fill(model, clips: np.ndarray, hidden: np.ndarray, samples: int = 16, seed: int = 0,
             temperature: float = 1.0, bones: bool | None = None, estimate: str | None = None,
             chunk_frames: int = 2048, batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(filled (N, T, D) float32 cm, spread (N, T, M) float32 cm, 0 where observed) for takes
    `clips` (N, T, D) and `hidden` (N, T, M) (True = hidden; hidden values may be NaN).
    `temperature` scales the latents (0: the one fill of z = 0); `bones`: fit the filled
    joints to the take's bone lengths afterwards (`bone_fit.fit_bones`; None: `chosen.GAP_BONE_FIT`).
    `estimate`: ``draws`` (the mean of the draws) or ``head`` (the model's mean head; the spread is
    still the draws' around it); None: `chosen.GAP_ESTIMATE` where the model has a head.  Takes
    are filled `batch` at a time."""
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
    base_all = base_fill(model, clips, hidden)
    zs, offsets = [], []  # every take's latents drawn at once, in take order: chunking changes nothing
    for i in range(n_take):
        frames = hidden[i].any(-1)
        zs.append(torch.randn((samples, int(frames.sum()), p), generator=gen) * temperature)
        offsets.append(np.concatenate([[0], np.cumsum(frames)]))
    for a in range(0, t_len, step):
        b = min(t_len, a + step)
        lo, hi = max(0, a - margin), min(t_len, b + margin)
        inner = slice(a - lo, b - lo)
        takes = [i for i in range(n_take) if hidden[i, a:b].any()]
        for g in range(0, len(takes), batch):
            group = takes[g : g + batch]
            x = torch.from_numpy(np.nan_to_num(clips[group, lo:hi])).to(device)
            h = torch.from_numpy(hidden[group, lo:hi]).to(device)
            draw = torch.zeros(h.shape[:2], dtype=torch.bool, device=device)
            draw[:, inner] = True  # the margins only condition; [a, b) is drawn here
            z = torch.cat([zs[i][:, offsets[i][a] : offsets[i][b]] for i in group], dim=1)
            base = None if base_all is None else torch.from_numpy(base_all[group, lo:hi]).to(device)
            draws = model.sample_hidden(x, h, samples, z=z, frames=draw, base=base).cpu().numpy()[:, :, inner, :p]
            if estimate == "head":
                mean = model.predict_mean(x, h, base=base).cpu().numpy()[:, inner, :p]
            else:
                mean = draws.mean(0)
            hid = hidden[group, a:b]
            h3 = np.repeat(hid, 3, axis=-1)
            seg = out[group, a:b, :p]
            seg[h3] = mean[h3]
            out[group, a:b, :p] = seg
            dev = (draws - mean[None]).reshape(samples, len(group), b - a, -1, 3)
            spread[group, a:b] = np.where(hid, np.sqrt((dev ** 2).sum(-1).mean(0)), 0.0)
    if bones:
        from .bone_fit import fit_bones

        out = fit_bones(out, hidden, model.skeleton)
    return out, spread
