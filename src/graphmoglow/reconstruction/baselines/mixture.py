"""``style_gaussian``: a mixture of joint Gaussians, one fitted on every training clip and one per
style (a group of training clips named alike); each take is filled by the component under which
its observed coordinates are most likely, or by the one of every clip where no style is clearly
more likely.

Where it sits: a `joint_gaussian.JointGaussianFiller` per component; `map`'s start and the
precision of its "joint" anchor when `chosen.MAP_START` names it.  Its arrays travel inside a
checkpoint like the joint Gaussian's (`to_arrays` / `load_arrays`).
"""

from __future__ import annotations

import re
from typing import Any, Iterable, Sequence

import numpy as np

from ...errors import GraphMoGlowError
from ..chosen import BASELINE_PARAMS
from .base import Filler, FrameBlocks, Training, _check, _training_sequences
from .joint_gaussian import JointGaussianFiller

#: a clip's style in a Bandai-Namco file name, ``dataset-2_{content}_{style}_{id}``
STYLE_PATTERN = r"_([A-Za-z]+)_\d+$"


def clip_groups(names: Iterable[str], pattern: str = STYLE_PATTERN) -> list[str | None]:
    """Each clip name's group: `pattern`'s first capture group, None where it does not match."""
    rule = re.compile(pattern)
    found = [rule.search(str(n)) for n in names]
    return [f.group(1) if f else None for f in found]


class StyleGaussianFiller(Filler):
    """A mixture of joint Gaussian fields: component 0 is the ``joint_gaussian`` of every training
    clip, components 1.. the joint Gaussians of the clips of one group each (a style).  A take's
    observed coordinates have an exact log-density under each component (the field's marginal,
    summed over chunks of `chunk` frames, `log_likelihoods`); the take is filled by the most likely
    group whose log-density beats component 0's by more than `margin` nats per observed
    coordinate and reaches `floor` nats per observed coordinate itself, else by component 0:
    motion unlike every group, or unlike the training data, keeps the plain joint Gaussian.  Its
    precisions are those of the component that fills the take.

    Args:
        half_width, ridge_cm2: the group components' window and ridge (None: the joint
            Gaussian's chosen ones); component 0 always has the chosen ones.
        margin: nats per observed coordinate a group must win by (None: the chosen one).
        floor: nats per observed coordinate a group's log-density must reach (without the
            ``-1/2 log 2 pi`` of each coordinate; None: the chosen one).
        chunk: frames per likelihood chunk (the dense field of `chunk` frames is cached per
            component: 50 MB at 40 frames and 21 joints).
        pattern: the regular expression whose first group names a training clip's group.
    """

    name = "style_gaussian"
    has_precision = True
    has_take_precision = True

    def __init__(self, half_width: int | None = None, ridge_cm2: float | None = None, margin: float | None = None,
                 floor: float | None = None, chunk: int = 40, pattern: str = STYLE_PATTERN) -> None:
        super().__init__()
        chosen = BASELINE_PARAMS.get("style_gaussian", {})
        self.half_width = int(chosen.get("half_width", 12) if half_width is None else half_width)
        self.ridge_cm2 = float(chosen.get("ridge_cm2", 1e-4) if ridge_cm2 is None else ridge_cm2)
        self.margin = float(chosen.get("margin", 0.0) if margin is None else margin)
        self.floor = float(chosen.get("floor", -np.inf) if floor is None else floor)
        if chunk < 1:
            raise GraphMoGlowError(f"style_gaussian: chunk must be >= 1 frame, got {chunk}")
        self.chunk, self.pattern = int(chunk), pattern
        self.components: list[JointGaussianFiller] = []
        self.groups: list[str] = []  # names of components 1..

    def fit(self, train: Training, val: np.ndarray | None = None, val_mask: np.ndarray | None = None,
            names: Sequence[str] | None = None) -> "StyleGaussianFiller":
        """Fit component 0 on every clip of `train` ([(T_i, D)]) and one component per group of
        `names` (the clips' names, one each; None: component 0 alone).  `val` is not used."""
        clips = _training_sequences(train)
        if names is not None and len(names) != len(clips):
            raise GraphMoGlowError(f"style_gaussian: {len(names)} clip names for {len(clips)} clips")
        self.mean_pose = np.concatenate(clips)[:, :-3].mean(axis=0)
        shortest = (max(len(c) for c in clips) - 1) // 2
        chosen = BASELINE_PARAMS["joint_gaussian"]
        self.components = [JointGaussianFiller(min(chosen["half_width"], shortest), chosen["ridge_cm2"]).fit(clips)]
        labels = clip_groups(names, self.pattern) if names is not None else [None] * len(clips)
        self.groups = sorted({g for g in labels if g is not None})
        for g in self.groups:
            member = [c for c, lab in zip(clips, labels) if lab == g]
            width = min(self.half_width, (max(len(c) for c in member) - 1) // 2)
            self.components.append(JointGaussianFiller(width, self.ridge_cm2).fit(member))
        return self

    def _require_components(self) -> list[JointGaussianFiller]:
        if not self.components:
            raise GraphMoGlowError("the style_gaussian baseline must be fitted on training data first")
        return self.components

    def _chunk_field(self, k: int, t_len: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Component k's dense field of `t_len` frames (Q, eta) and its log-normaliser
        ``1/2 log|Q| - 1/2 eta^T Q^-1 eta`` (cached)."""
        import scipy.linalg

        cache = self.__dict__.setdefault("_fields", {})
        if (k, t_len) not in cache:
            q, eta = self.components[k].dense_field(t_len)
            factor = scipy.linalg.cho_factor(q)
            const = float(np.log(np.diag(factor[0])).sum() - 0.5 * eta @ scipy.linalg.cho_solve(factor, eta))
            cache[k, t_len] = (q, eta, const)
        return cache[k, t_len]

    def log_likelihoods(self, clips: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, K) log-density (nats, up to one constant per take) of each take's observed pose
        coordinates under each component, summed over chunks of `chunk` frames, and (N,) the
        number of observed coordinates."""
        import scipy.linalg

        clips, mask, m = _check(clips, mask)
        comps = self._require_components()
        n, t_len = mask.shape[:2]
        out = np.zeros((n, len(comps)))
        hidden = np.repeat(mask, 3, axis=-1)
        pose = np.where(hidden, 0.0, np.nan_to_num(clips[..., : 3 * m].astype(np.float64)))
        for a in range(0, t_len, self.chunk):
            sl = slice(a, min(a + self.chunk, t_len))
            length = sl.stop - sl.start
            x = pose[:, sl].reshape(n, -1)
            hid = hidden[:, sl].reshape(n, -1)
            for k in range(len(comps)):
                q, eta, const = self._chunk_field(k, length)
                qx = x @ q
                energy = 0.5 * (x * qx).sum(axis=1) - x @ eta
                for i in range(n):
                    h = hid[i]
                    if h.any():  # the hidden coordinates integrated out
                        factor = scipy.linalg.cho_factor(q[np.ix_(h, h)])
                        b = eta[h] - qx[i, h]
                        energy[i] -= 0.5 * b @ scipy.linalg.cho_solve(factor, b) - np.log(np.diag(factor[0])).sum()
                out[:, k] += const - energy
        return out, (~hidden).reshape(n, -1).sum(axis=1)

    def choose_components(self, clips: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(N,) the component that fills each take (0: every clip's)."""
        ll, n_obs = self.log_likelihoods(clips, mask)
        if ll.shape[1] == 1:
            return np.zeros(len(ll), dtype=np.int64)
        best = 1 + ll[:, 1:].argmax(axis=1)
        per = np.maximum(n_obs, 1)
        top = ll[np.arange(len(ll)), best]
        return np.where((top - ll[:, 0] > self.margin * per) & (top >= self.floor * per), best, 0)

    def _fill_pose(self, out: np.ndarray, mask: np.ndarray, m: int, collect: Any = None) -> None:
        if self._require_fit().shape[0] != 3 * m:
            raise GraphMoGlowError(f"fitted on {self.mean_pose.shape[0] // 3} joints, clips have {m}")
        pick = self.choose_components(out, mask)
        self.last_choice = pick
        for k in np.unique(pick):
            rows = np.flatnonzero(pick == k)
            part = out[rows].copy()
            sub: Any = None
            if isinstance(collect, list):
                sub = [collect[i] for i in rows]
            elif collect is not None:
                sub = FrameBlocks(len(rows), mask.shape[1])
            self.components[k]._fill_pose(part, mask[rows], m, sub)
            out[rows] = part
            if isinstance(collect, list):
                for i, q in zip(rows, sub):
                    collect[i] = q
            elif collect is not None:
                for g, block in enumerate(sub.blocks):
                    s, f = np.nonzero(sub.group == g)
                    collect.add(rows[s], f, block)

    def to_arrays(self, compact: bool = False) -> dict[str, np.ndarray]:
        """The fitted state as a dict of arrays: each component's (``c{k}.`` + its key), the
        group names (UTF-8 bytes, newline-separated), the margin, floor and chunk."""
        out = {"mean_pose": self._require_fit(), "margin": np.asarray(self.margin), "floor": np.asarray(self.floor),
               "chunk": np.asarray(self.chunk),
               "groups": np.frombuffer("\n".join(self.groups).encode(), dtype=np.uint8).copy()}
        for k, comp in enumerate(self._require_components()):
            out.update({f"c{k}.{key}": v for key, v in comp.to_arrays(compact).items()})
        return out

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> "StyleGaussianFiller":
        """Restore `to_arrays`' state: this filler then fills as the one that was fitted."""
        try:
            self.mean_pose = np.asarray(arrays["mean_pose"], dtype=np.float64)
            self.margin, self.floor, self.chunk = float(arrays["margin"]), float(arrays["floor"]), int(arrays["chunk"])
            text = bytes(np.asarray(arrays["groups"], dtype=np.uint8)).decode()
        except (KeyError, UnicodeDecodeError) as e:
            raise GraphMoGlowError(f"style_gaussian arrays are incomplete or damaged ({e})") from None
        self.groups = text.split("\n") if text else []
        self.components = []
        for k in range(1 + len(self.groups)):
            part = {key.split(".", 1)[1]: v for key, v in arrays.items() if key.startswith(f"c{k}.")}
            if not part:
                raise GraphMoGlowError(f"style_gaussian arrays lack component {k} of {1 + len(self.groups)}")
            self.components.append(JointGaussianFiller().load_arrays(part))
        self.half_width = self.components[-1].half_width
        self.ridge_cm2 = self.components[-1].ridge_cm2
        self.__dict__.pop("_fields", None)
        return self
