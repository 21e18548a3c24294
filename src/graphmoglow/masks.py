"""Missing-marker settings: which joints are hidden, in which frames (paper Sec. IV-A).

Used by `graphmoglow generate` (hide markers in the seed history) and `graphmoglow
reconstruct` (hide markers of complete files for evaluation).  A mask is a bool array
(N, T, M) called ``hidden`` wherever it is passed, with **True = hidden / missing**; only the
model API's ``history_mask`` (graphmoglow.models) is its negation (True = observed), and the
callers convert right where they call the model.

Joint settings (``--mask``):

* ``none``: nothing hidden.
* a named group of the skeleton (``right_arm``, ``left_leg``, ...; ``skeleton.groups``),
  several joined with ``+`` (``right_arm+left_leg``);
* ``randomK`` (``random4``): K distinct joints per sequence, drawn from a numpy
  Generator seeded with ``--seed`` so the same seed hides the same joints;
* ``JOINT,JOINT,...``: joints by name (either naming of the skeleton) or by index.

Temporal extent (``--gaps``):

* not given: the hidden joints are hidden in the *default span* the caller chooses
  (the seed history for generation; the first H frames for reconstruction, as in the paper);
* ``START:END[,START:END...]``: frame intervals, END exclusive (Python slices; negative
  numbers count from the end), applied to the hidden joints, or to every joint when the
  joint setting is ``none``;
* ``random:RATE:MEANLEN``: a capture-dropout model.  For every joint concerned (as above)
  and every frame, a dropout burst starts with probability RATE (a discrete Poisson process,
  RATE bursts per frame on average); its length is ``1 + Poisson(MEANLEN - 1)`` frames, so the
  mean burst length is MEANLEN.  Bursts may overlap and run off the end of the take.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .errors import GraphMoGlowError
from .skeleton import Skeleton

_RANDOM_K = re.compile(r"^random(\d+)$")


@dataclass(frozen=True)
class MaskSetting:
    """A parsed ``--mask`` / ``--gaps`` pair, independent of sizes until `build` is called.

    Arguments:
        spec: the ``--mask`` text it came from (kept for headers).
        joints: fixed hidden joint indices (empty for ``none`` and ``randomK``).
        random_k: number of joints drawn per sequence (0 if fixed).
        gaps: ``None`` (default span), a tuple of (start, end) intervals, or a
            ("random", rate, mean_length) triple.
    """

    spec: str
    joints: tuple[int, ...]
    random_k: int = 0
    gaps: tuple | None = None
    gaps_spec: str | None = None

    @property
    def hides_nothing(self) -> bool:
        return not self.joints and self.random_k == 0 and self.gaps is None

    def build(
        self,
        n_sequences: int,
        n_frames: int,
        n_joints: int,
        seed: int | None = 0,
        default_span: tuple[int, int] | None = None,
    ) -> np.ndarray:
        """The hidden markers (n_sequences, n_frames, n_joints) bool, True = hidden.

        `default_span` = (start, end) frames hidden when no ``--gaps`` were given
        (all frames if None).  The same `seed` always gives the same mask.
        """
        rng = np.random.default_rng(seed)
        joint_sel = np.zeros((n_sequences, n_joints), dtype=bool)
        if self.random_k:
            if self.random_k > n_joints:
                raise GraphMoGlowError(f"--mask {self.spec}: only {n_joints} joints to choose from")
            for i in range(n_sequences):
                joint_sel[i, rng.choice(n_joints, size=self.random_k, replace=False)] = True
        elif self.joints:
            joint_sel[:, list(self.joints)] = True
        elif self.gaps is not None:
            # Gaps without a joint setting: dropouts of every marker.
            joint_sel[:] = True
        mask = np.zeros((n_sequences, n_frames, n_joints), dtype=bool)
        if not joint_sel.any():
            return mask
        if self.gaps is None:
            start, end = default_span if default_span is not None else (0, n_frames)
            frames = np.zeros(n_frames, dtype=bool)
            frames[slice(start, end)] = True
            mask[:] = frames[None, :, None] & joint_sel[:, None, :]
        elif self.gaps[0] == "random":
            _, rate, mean_len = self.gaps
            starts = rng.random((n_sequences, n_frames, n_joints)) < rate
            lengths = 1 + rng.poisson(max(mean_len - 1.0, 0.0), size=starts.shape)
            for i, t, j in zip(*np.nonzero(starts & joint_sel[:, None, :])):
                mask[i, t : t + lengths[i, t, j], j] = True
        else:
            frames = np.zeros(n_frames, dtype=bool)
            for start, end in self.gaps:
                frames[slice(start, end)] = True
            mask[:] = frames[None, :, None] & joint_sel[:, None, :]
        return mask


def _group_list(skeleton: Skeleton) -> str:
    return ", ".join(["none", *skeleton.groups, "randomK (e.g. random4)", "JOINT,JOINT,..."])


def parse_mask(spec: str | None, skeleton: Skeleton, gaps: str | None = None) -> MaskSetting:
    """Parse ``--mask`` (and ``--gaps``) against a skeleton; unknown names raise one-line errors."""
    spec = (spec or "none").strip()
    joints: list[int] = []
    random_k = 0
    m = _RANDOM_K.match(spec)
    if spec == "none":
        pass
    elif m:
        random_k = int(m.group(1))
        if not 1 <= random_k <= skeleton.n_joints:
            raise GraphMoGlowError(f"--mask {spec}: K must be 1..{skeleton.n_joints}")
    elif "," in spec or spec not in skeleton.groups and "+" not in spec:
        for part in spec.split(","):
            part = part.strip()
            if not part:
                continue
            if part in skeleton.groups:
                joints.extend(skeleton.groups[part])
                continue
            try:
                joints.append(skeleton.index(part))
            except GraphMoGlowError:
                raise GraphMoGlowError(
                    f"--mask: unknown group or joint {part!r}; settings: {_group_list(skeleton)}; "
                    f"joints: {', '.join(skeleton.names)}"
                ) from None
    else:
        for part in spec.split("+"):
            if part not in skeleton.groups:
                raise GraphMoGlowError(
                    f"--mask: unknown group {part!r}; settings: {_group_list(skeleton)}"
                )
            joints.extend(skeleton.groups[part])
    return MaskSetting(
        spec=spec,
        joints=tuple(sorted(set(joints))),
        random_k=random_k,
        gaps=parse_gaps(gaps),
        gaps_spec=gaps,
    )


def parse_gaps(text: str | None) -> tuple | None:
    """``--gaps`` text -> None, ((start, end), ...) or ("random", rate, mean_length)."""
    if text is None or not text.strip():
        return None
    text = text.strip()
    if text.startswith("random"):
        parts = text.split(":")
        try:
            if len(parts) != 3:
                raise ValueError
            rate, mean_len = float(parts[1]), float(parts[2])
        except ValueError:
            raise GraphMoGlowError(f"--gaps {text!r}: expected random:RATE:MEANLEN") from None
        if not (0.0 <= rate <= 1.0) or mean_len < 1.0:
            raise GraphMoGlowError(f"--gaps {text!r}: need 0 <= RATE <= 1 (per frame) and MEANLEN >= 1 (frames)")
        return ("random", rate, mean_len)
    out = []
    for part in text.split(","):
        try:
            a, b = part.split(":")
            out.append((int(a), int(b)))
        except ValueError:
            raise GraphMoGlowError(
                f"--gaps: bad interval {part!r}; expected START:END[,START:END] or random:RATE:MEANLEN"
            ) from None
    return tuple(out)


def mask_from_nans(clips: np.ndarray) -> np.ndarray:
    """Hidden markers (..., T, M) bool: joints with any NaN coordinate in features (..., T, 3M+3)."""
    m = (clips.shape[-1] - 3) // 3
    pose = clips[..., : 3 * m].reshape(*clips.shape[:-1], m, 3)
    return np.isnan(pose).any(axis=-1)


def apply_mask(clips: np.ndarray, hidden: np.ndarray, value: float = np.nan) -> np.ndarray:
    """A copy of features (..., T, 3M+3) with the `hidden` (..., T, M) joints' coordinates set to `value`."""
    out = np.array(clips, copy=True)
    m = hidden.shape[-1]
    pose = out[..., : 3 * m].reshape(*out.shape[:-1], m, 3)
    pose[hidden] = value
    return out


def protocol_mask(spec: str, skeleton: Skeleton, n: int, t_len: int, history: int, kind: str = "paper",
                  fps: float | None = None, seed: int | None = 0) -> np.ndarray:
    """The hidden markers (n, t_len, M) of one evaluation setting: markers `spec` (a ``--mask``
    setting) hidden where `kind` says -- ``paper``: the first `history` frames (the paper's
    protocol, Sec. IV-A); ``gapS``: one gap of S seconds centred in the window (needs `fps`);
    ``random:RATE:MEANLEN``: random dropouts (``--gaps`` syntax).  The one builder of the
    masks `reproduce`, the gap table, the benchmarks and the experiments score on."""
    if kind.startswith("random"):
        return parse_mask(spec, skeleton, gaps=kind).build(n, t_len, skeleton.n_joints, seed=seed)
    setting = parse_mask(spec, skeleton)
    if kind == "paper":
        return setting.build(n, t_len, skeleton.n_joints, seed=seed, default_span=(0, history))
    if not kind.startswith("gap") or fps is None:
        raise GraphMoGlowError(f"mask kind {kind!r}: use paper, gapSECONDS (with fps) or random:RATE:MEANLEN")
    length = int(round(float(kind[3:]) * fps))
    a = (t_len - length) // 2
    return setting.build(n, t_len, skeleton.n_joints, seed=seed, default_span=(a, a + length))


def training_mask(rng: np.random.Generator, n_frames: int, skeleton: Skeleton) -> np.ndarray:
    """One random hidden-marker mask (n_frames, M) of the kinds gap filling meets, for training
    `gapflow.GapFlow`: which joints -- a named group (40 %), two groups (15 %), K random joints,
    K = 1..8 (35 %), each joint with p = 0.3 (10 %); when -- the first 1..20 frames (the paper's
    protocol, 25 %), the last 1..20 (10 %), one gap of 1..50 frames anywhere (45 %), random
    dropouts at 0.02 bursts per frame of mean length 10 (20 %).  Never every marker of a frame."""
    m = skeleton.n_joints
    groups = [tuple(g) for g in skeleton.groups.values()] or [(j,) for j in range(m)]
    u = rng.random()
    joints = np.zeros(m, dtype=bool)
    if u < 0.40:
        joints[list(groups[rng.integers(len(groups))])] = True
    elif u < 0.55:
        for g in rng.choice(len(groups), size=min(2, len(groups)), replace=False):
            joints[list(groups[g])] = True
    elif u < 0.90:
        joints[rng.choice(m, size=int(rng.integers(1, min(8, m - 1) + 1)), replace=False)] = True
    else:
        joints = rng.random(m) < 0.3
    if not joints.any() or joints.all():
        joints[:] = False
        joints[rng.integers(m)] = True
    mask = np.zeros((n_frames, m), dtype=bool)
    v = rng.random()
    if v < 0.25:
        mask[: int(rng.integers(1, 21)), joints] = True
    elif v < 0.35:
        mask[n_frames - int(rng.integers(1, 21)):, joints] = True
    elif v < 0.80:
        length = int(rng.integers(1, min(50, n_frames - 2) + 1))
        a = int(rng.integers(0, n_frames - length + 1))
        mask[a : a + length, joints] = True
    else:
        starts = rng.random((n_frames, m)) < 0.02
        lengths = 1 + rng.poisson(9.0, size=starts.shape)
        for t, j in zip(*np.nonzero(starts & joints[None, :])):
            mask[t : t + lengths[t, j], j] = True
        if not mask.any():
            t = int(rng.integers(n_frames))
            mask[t : t + 10, joints] = True
    return mask
