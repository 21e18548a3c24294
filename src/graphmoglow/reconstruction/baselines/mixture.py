"""``style_gaussian``: a mixture of joint Gaussians, one fitted on every training clip and one per
style (a group of training clips named alike, or, where no name gives one, a group found by
clustering the clips: `cluster_clips`); each take is filled by the component under which its
observed coordinates are most likely, or by the one of every clip where no style is clearly more
likely.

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


def _clip_summary(clip: np.ndarray) -> np.ndarray:
    """A clip's k-means features: the mean pose, its spread, the mean speed of each coordinate
    and the mean controls."""
    pose = clip[:, :-3]
    speed = np.abs(np.diff(pose, axis=0)).mean(axis=0) if len(pose) > 1 else np.zeros(pose.shape[1])
    return np.concatenate([pose.mean(axis=0), pose.std(axis=0), speed, clip[:, -3:].mean(axis=0)])


def _chunk_starts(t_len: int, length: int) -> list[int]:
    """The first frames of the `length`-frame chunks a take of `t_len` frames is scored in: every
    `length` frames, and one more ending at the take's last frame (it may overlap the one before);
    none when the take is shorter than a chunk."""
    if t_len < length:
        return []
    return sorted(set(range(0, t_len - length + 1, length)) | {t_len - length})


def _kmeans(x: np.ndarray, k: int, rng: np.random.Generator, restarts: int = 5, steps: int = 50) -> np.ndarray:
    """(N,) labels of the lowest-inertia k-means of `x` (N, F) over `restarts` k-means++ seedings."""
    best: tuple[float, np.ndarray] | None = None
    for _ in range(restarts):
        centres = x[rng.choice(len(x), 1)]
        for _ in range(k - 1):
            d2 = ((x[:, None] - centres[None]) ** 2).sum(-1).min(axis=1)
            pick = rng.choice(len(x), p=d2 / d2.sum()) if d2.sum() > 0 else rng.choice(len(x))
            centres = np.vstack([centres, x[pick]])
        for _ in range(steps):
            labels = ((x[:, None] - centres[None]) ** 2).sum(-1).argmin(axis=1)
            moved = np.array([x[labels == j].mean(axis=0) if (labels == j).any() else centres[j] for j in range(k)])
            if np.allclose(moved, centres):
                break
            centres = moved
        inertia = float(((x - centres[labels]) ** 2).sum())
        if best is None or inertia < best[0]:
            best = (inertia, labels)
    assert best is not None
    return best[1]


def cluster_clips(clips: Sequence[np.ndarray], k: int, half_width: int = 12, ridge_cm2: float = 1e-4,
                  iters: int = 10, seed: int = 0) -> np.ndarray:
    """(n_clips,) a group for each training clip (T_i, 3M + 3) without labels: k-means of the
    clips' summaries (`_clip_summary`, standardised), then hard EM -- each clip moved to the group
    under whose joint Gaussian (window `half_width`) its window-long chunks are most likely --
    until no clip moves or after `iters` rounds.  The EM scores each clip under Gaussians it helped
    fit, so it keeps a clip where it is (on Bandai-2: 61 moves of 770 clips over 9 rounds); split
    halves (each scored under the other's fits) collapse every clip into the best-estimated group
    instead.  Groups left empty are
    dropped and the rest renumbered 0..; clips shorter than a window keep their group, or join the
    largest where their group holds under two windows."""
    import scipy.linalg

    rng = np.random.default_rng(seed)
    feats = np.array([_clip_summary(c) for c in clips])
    feats = (feats - feats.mean(axis=0)) / (feats.std(axis=0) + 1e-9)
    labels = _kmeans(feats, k, rng)
    width = 2 * half_width + 1
    windows = np.array([max(0, len(c) - width + 1) for c in clips])
    chunks, owner = [], []
    for i, c in enumerate(clips):
        for a in _chunk_starts(len(c), width):
            chunks.append(c[a : a + width, :-3].ravel())
            owner.append(i)
    x, owner = np.array(chunks).reshape(len(chunks), -1), np.array(owner, dtype=np.int64)
    for _ in range(iters if len(chunks) else 0):
        groups = np.unique(labels)
        ll = np.full((len(clips), len(groups)), -np.inf)
        for j, g in enumerate(groups):
            if windows[labels == g].sum() < 2:  # no covariance: the group is emptied
                continue
            comp = JointGaussianFiller(half_width, ridge_cm2, controls=False).fit([c for c, lab in zip(clips, labels) if lab == g])
            mean, prec = comp._window_model(np.ones(width, dtype=bool))
            log_det = np.log(np.diag(scipy.linalg.cho_factor(prec)[0])).sum()
            d = x - mean
            ll[:, j] = np.bincount(owner, log_det - 0.5 * np.einsum("ij,ij->i", d @ prec, d), len(clips))
        movable = (windows > 0) & np.isfinite(ll).any(axis=1)
        moved = np.where(movable, groups[ll.argmax(axis=1)], labels)
        if (moved == labels).all():
            break
        labels = moved
    groups = np.unique(labels)
    held = np.array([windows[labels == g].sum() for g in groups])
    if (held < 2).any():
        labels = np.where(np.isin(labels, groups[held < 2]), groups[held.argmax()], labels)
    return np.unique(labels, return_inverse=True)[1]


class StyleGaussianFiller(Filler):
    """A mixture of joint Gaussian fields: component 0 is the ``joint_gaussian`` of every training
    clip, components 1.. the joint Gaussians of the clips of one group each (a style).  A take's
    observed coordinates have a log-density under each component (`log_likelihoods`: the exact
    marginal of each chunk of the shortest window, summed over the chunks); the take is filled by the most likely
    group whose log-density beats component 0's by more than `margin` nats per observed
    coordinate and reaches `floor` nats per observed coordinate itself, else by component 0:
    motion unlike every group, or unlike the training data, keeps the plain joint Gaussian.  Its
    precisions are those of the component that fills the take.

    Args:
        half_width: the group components' window (None: the chosen one), narrowed to what each
            group's longest training clip holds; component 0 has the joint Gaussian's chosen
            ridge (and by default its window).
        ridge_cm2: the group components' ridge (None: the chosen one).
        margin: nats per observed coordinate a group must win by (None: the chosen one).
        floor: nats per observed coordinate a group's log-density must reach (without the
            ``-1/2 log 2 pi`` of each coordinate; None: the chosen one).
        pattern: the regular expression whose first group names a training clip's group (None:
            names are not read).
        controls: every component conditions on the root's controls too (`window._WindowFiller`;
            None: the chosen setting); the likelihoods still score the pose coordinates alone.
        clusters: how many groups `cluster_clips` finds where no clip's name gives one (None:
            the chosen number; fewer where the training data hold under two windows per
            coordinate of a window for each; 0 or 1: component 0 alone).
        base_half_width: component 0's window (None: the chosen joint Gaussian's), narrowed to
            what the longest training clip holds.
    """

    name = "style_gaussian"
    has_precision = True
    has_take_precision = True

    def __init__(self, half_width: int | None = None, ridge_cm2: float | None = None, margin: float | None = None,
                 floor: float | None = None, pattern: str | None = STYLE_PATTERN, base_half_width: int | None = None,
                 controls: bool | None = None, clusters: int | None = None) -> None:
        super().__init__()
        chosen = BASELINE_PARAMS.get("style_gaussian", {})
        self.half_width = int(chosen.get("half_width", 12) if half_width is None else half_width)
        joint = BASELINE_PARAMS["joint_gaussian"]["half_width"]
        self.base_half_width = int(joint if base_half_width is None else base_half_width)
        self.ridge_cm2 = float(chosen.get("ridge_cm2", 1e-4) if ridge_cm2 is None else ridge_cm2)
        self.margin = float(chosen.get("margin", 0.0) if margin is None else margin)
        self.floor = float(chosen.get("floor", -np.inf) if floor is None else floor)
        self.pattern = pattern
        self.clusters = int(chosen.get("clusters", 0) if clusters is None else clusters)
        self.controls = bool(chosen.get("controls", False) if controls is None else controls)
        self.components: list[JointGaussianFiller] = []
        self.groups: list[str] = []  # names of components 1..

    def fit(self, train: Training, val: np.ndarray | None = None, val_mask: np.ndarray | None = None,
            names: Sequence[str] | None = None) -> "StyleGaussianFiller":
        """Fit component 0 on every clip of `train` ([(T_i, D)]) and one component per group of
        `names` (the clips' names, one each), or, where no name gives a group, per group that
        `cluster_clips` finds (named ``cluster1``..).  `val` is not used."""
        clips = _training_sequences(train)
        if names is not None and len(names) != len(clips):
            raise GraphMoGlowError(f"style_gaussian: {len(names)} clip names for {len(clips)} clips")
        self.mean_pose = np.concatenate(clips)[:, :-3].mean(axis=0)
        labels = clip_groups(names, self.pattern) if names is not None and self.pattern else [None] * len(clips)
        if all(lab is None for lab in labels):
            labels = self._clusters_of(clips)
        self.groups = sorted({g for g in labels if g is not None})
        members = [[c for c, lab in zip(clips, labels) if lab == g] for g in self.groups]
        # component 0 is exactly the chosen joint Gaussian; the groups share one window, narrowed to
        # what the shortest group's longest clip holds (the likelihoods score chunks of the
        # shortest window of all, under each component's marginal of it)
        chosen = BASELINE_PARAMS["joint_gaussian"]
        longest = lambda mem: (max(len(c) for c in mem) - 1) // 2
        width = min([self.half_width] + [longest(mem) for mem in members])
        base = JointGaussianFiller(min(self.base_half_width, longest(clips)), chosen["ridge_cm2"], controls=self.controls)
        self.components = [base.fit(clips)]
        self.components += [JointGaussianFiller(width, self.ridge_cm2, controls=self.controls).fit(mem) for mem in members]
        self.half_width = width
        self.__dict__.pop("_densities", None)
        return self

    def _clusters_of(self, clips: list[np.ndarray]) -> list[str | None]:
        """Each clip's `cluster_clips` group name (all None where the data hold too few windows
        for two groups)."""
        width = min(self.half_width, (max(len(c) for c in clips) - 1) // 2)
        dim = (2 * width + 1) * (clips[0].shape[1] - 3)
        windows = sum(max(0, len(c) - 2 * width) for c in clips)
        k = min(self.clusters, windows // (2 * dim))
        if k < 2:
            return [None] * len(clips)
        return [f"cluster{g + 1}" for g in cluster_clips(clips, k, width, self.ridge_cm2)]

    def _require_components(self) -> list[JointGaussianFiller]:
        if not self.components:
            raise GraphMoGlowError("the style_gaussian baseline must be fitted on training data first")
        return self.components

    def _window_density(self, k: int, length: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Component k's Gaussian of the pose coordinates of `length` consecutive frames (its
        window, or the marginal of the window's first `length` frames; with the controls, their
        marginal too: the controls integrated out): precision P, ``eta = P mu`` and the
        log-normaliser ``1/2 log|P| - 1/2 mu^T P mu`` (cached)."""
        import scipy.linalg

        cache = self.__dict__.setdefault("_densities", {})
        if (k, length) not in cache:
            comp = self.components[k]
            exists = np.arange(2 * comp.half_width + 1) < length
            if comp.control_scale is None:
                mean, prec = comp._window_model(exists)
            else:  # the marginal of (S + r I) over the pose coordinates is their own block + r I
                full_mean, cov = comp.window_stats(comp.half_width)
                per = len(comp.mean_pose)
                keep = np.repeat(exists, per) & np.tile(np.arange(per) < per - 3, len(exists))
                prec = np.linalg.inv(cov[np.ix_(keep, keep)] + comp.ridge_cm2 * np.eye(int(keep.sum())))
                mean, prec = full_mean[keep], (prec + prec.T) / 2
            eta = prec @ mean
            factor = scipy.linalg.cho_factor(prec)
            cache[k, length] = (prec, eta, float(np.log(np.diag(factor[0])).sum() - 0.5 * mean @ eta))
        return cache[k, length]

    def log_likelihoods(self, clips: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, K) log-density (nats, without ``-1/2 log 2 pi`` per coordinate) of each take's
        observed pose coordinates under each component, and (N,) their number.  A take is scored
        in chunks of the shortest component window (2h + 1 frames; the last chunk ends at the
        take's last frame, so it may overlap the one before; a take shorter than that is one
        chunk), each chunk by the exact marginal of its observed coordinates under the component's
        Gaussian of that many frames: a
        pseudo-likelihood that costs one small solve per chunk, with no field to build."""
        import scipy.linalg

        clips, mask, m = _check(clips, mask)
        comps = self._require_components()
        n, t_len = mask.shape[:2]
        length = min(2 * min(c.half_width for c in comps) + 1, t_len)
        starts = _chunk_starts(t_len, length)
        out = np.zeros((n, len(comps)))
        hidden = np.repeat(mask, 3, axis=-1)
        pose = np.where(hidden, 0.0, np.nan_to_num(clips[..., : 3 * m].astype(np.float64)))
        n_obs = np.zeros(n, dtype=np.int64)
        for a in starts:
            x = pose[:, a : a + length].reshape(n, -1)
            hid = hidden[:, a : a + length].reshape(n, -1)
            n_obs += (~hid).sum(axis=1)
            for k in range(len(comps)):
                q, eta, const = self._window_density(k, length)
                qx = x @ q
                energy = 0.5 * (x * qx).sum(axis=1) - x @ eta
                for i in range(n):
                    h = hid[i]
                    if h.any():  # the hidden coordinates integrated out
                        factor = scipy.linalg.cho_factor(q[np.ix_(h, h)])
                        b = eta[h] - qx[i, h]
                        energy[i] -= 0.5 * b @ scipy.linalg.cho_solve(factor, b) - np.log(np.diag(factor[0])).sum()
                out[:, k] += const - energy
        return out, n_obs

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
        group names (UTF-8 bytes, newline-separated), the margin and the floor."""
        out = {"mean_pose": self._require_fit(), "margin": np.asarray(self.margin), "floor": np.asarray(self.floor),
               "groups": np.frombuffer("\n".join(self.groups).encode(), dtype=np.uint8).copy()}
        for k, comp in enumerate(self._require_components()):
            out.update({f"c{k}.{key}": v for key, v in comp.to_arrays(compact).items()})
        return out

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> "StyleGaussianFiller":
        """Restore `to_arrays`' state: this filler then fills as the one that was fitted."""
        try:
            self.mean_pose = np.asarray(arrays["mean_pose"], dtype=np.float64)
            self.margin, self.floor = float(arrays["margin"]), float(arrays["floor"])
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
        self.base_half_width = self.components[0].half_width
        self.controls = self.components[0].control_scale is not None
        if any((c.control_scale is not None) != self.controls for c in self.components):
            raise GraphMoGlowError("style_gaussian arrays: the components differ in whether they hold the controls")
        self.ridge_cm2 = self.components[-1].ridge_cm2
        if len({c.half_width for c in self.components[1:]}) > 1:
            raise GraphMoGlowError("style_gaussian arrays: the group components' windows differ")
        self.__dict__.pop("_densities", None)
        return self
