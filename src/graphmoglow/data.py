"""Prepared data sets: lazy windows, clip-level splits, normalisation statistics, loading.

`graphmoglow.prepare` writes a prepared folder (layout in docs/FORMATS.md) with the
helpers here; training, evaluation and reconstruction read it back through
`load_prepared`.  Windows are never materialised all at once for training: a
`WindowIndex` maps window i to (clip, start frame) and `WindowDataset` slices the clip's
frames on demand.  (The folder's ``clips`` arrays hold the windows once more, because the
contract asks for them; they are built in one pass from the index.)  The training batches
drawn from these windows (`WindowBatches`, `augment`) live in `graphmoglow.batches`.

Window policy: stride = round(window * (1 - overlap)) >= 1, windows start at 0, stride,
2 * stride, ...; when the last one does not reach the clip's end, one more window aligned
to the end is added so the tail is used.  A clip shorter than the window yields no window
but stays in the split's ``frames`` (evaluation uses whole clips); prepare counts such clips
in meta.json ``short_clips``.

Where it sits: between the prepared folder on disk and every job that reads it (train,
generate, reconstruct's Gaussian starts, nll, inspect); a damaged ``meta.json`` or split
raises `InputFileError` here, when the folder is opened or a split first read.
"""

from __future__ import annotations

import fnmatch
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .batches import WindowBatches, augment  # noqa: F401 (re-exported: the training batches)
from .errors import GraphMoGlowError, InputFileError
from .features import mirror, reverse
from .io.reading import finite_number, read_npz, reason
from .skeleton import Skeleton

SPLITS = ("train", "val", "test")

#: Floor on the per-channel standard deviation (cm, or rad/frame for the rotational channel),
#: so that a channel that never varies (e.g. a joint fixed in the root frame) cannot blow
#: up the standardisation.
STD_FLOOR = 1e-3


def window_stride(window: int, overlap: float) -> int:
    """Frames between window starts: round(window * (1 - overlap)), at least 1."""
    if not 0.0 <= overlap < 1.0:
        raise GraphMoGlowError(f"overlap must be in [0, 1), got {overlap}")
    return max(1, int(round(window * (1.0 - overlap))))


def window_starts(length: int, window: int, stride: int) -> np.ndarray:
    """Start frames of the windows of one clip of `length` frames (empty if it is too short)."""
    if length < window:
        return np.zeros(0, dtype=np.int64)
    starts = np.arange(0, length - window + 1, stride, dtype=np.int64)
    if starts[-1] != length - window:
        starts = np.append(starts, length - window)  # a last window flush with the clip's end
    return starts


class WindowIndex:
    """Window i -> (clip index, start frame), computed from clip lengths alone.

    Arguments:
        clip_lengths: frames per clip.
        window: frames per window.
        overlap: fraction of a window shared with the next one, in [0, 1).

    Example: ``WindowIndex([100, 50], 80, 0.5)`` has windows (0, 0) and (0, 20); clip 1 is
    too short and has none.
    """

    def __init__(self, clip_lengths: Sequence[int], window: int, overlap: float = 0.5):
        self.window = int(window)
        self.stride = window_stride(self.window, overlap)
        self.clip_lengths = np.asarray(clip_lengths, dtype=np.int64)
        per_clip = [window_starts(int(n), self.window, self.stride) for n in self.clip_lengths]
        self.counts = np.array([len(s) for s in per_clip], dtype=np.int64)
        self.window_clip = np.repeat(np.arange(len(per_clip), dtype=np.int64), self.counts)
        self.window_start = np.concatenate(per_clip) if per_clip else np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return int(len(self.window_clip))

    def __getitem__(self, i: int) -> tuple[int, int]:
        return int(self.window_clip[i]), int(self.window_start[i])

    def keep_clips(self, keep: np.ndarray) -> "WindowIndex":
        """The same index with only the windows of the clips where `keep` (C,) is True."""
        out = WindowIndex.__new__(WindowIndex)
        out.window, out.stride, out.clip_lengths = self.window, self.stride, self.clip_lengths
        out.counts = np.where(keep, self.counts, 0)
        sel = np.asarray(keep, dtype=bool)[self.window_clip]
        out.window_clip, out.window_start = self.window_clip[sel], self.window_start[sel]
        return out

    @property
    def short_clips(self) -> np.ndarray:
        """Indices of clips shorter than the window (no window, kept for evaluation)."""
        return np.flatnonzero(self.counts == 0)


class WindowDataset:
    """Windows (W, D) float32 sliced on demand from a split's concatenated frames.

    Arguments:
        frames: (F, D) every clip of the split, concatenated.
        clip_lengths: (C,) frames per clip (they sum to F).
        index: the `WindowIndex` of those clips.
    """

    def __init__(self, frames: np.ndarray, clip_lengths: Sequence[int], index: WindowIndex):
        self.frames = frames
        self.offsets = np.concatenate([[0], np.cumsum(np.asarray(clip_lengths, dtype=np.int64))])
        if self.offsets[-1] != len(frames):
            raise GraphMoGlowError(f"clip lengths sum to {self.offsets[-1]} but there are {len(frames)} frames")
        self.index = index

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> np.ndarray:
        c, s = self.index[i]
        a = self.offsets[c] + s
        return self.frames[a : a + self.index.window]

    def with_frame_before(self, i: int) -> np.ndarray:
        """Window i and the frame before it, (W + 1, D), for time reversal: reversing a window
        needs the step *into* its first frame (`features.reverse`'s `before`).  A window at its
        clip's start moves one frame later when the clip is longer than the window; a clip of
        exactly one window has no frame before, and its window comes back alone, (W, D)."""
        c, s = self.index[i]
        a = self.offsets[c] + s
        w = self.index.window
        if s == 0 and self.index.clip_lengths[c] > w:
            a += 1
        return self.frames[a - 1 : a + w] if a > self.offsets[c] else self.frames[a : a + w]

    def span(self, i: int, length: int, before: int = 0) -> np.ndarray:
        """`length` frames of window i's clip from `before` frames before the window's first, moved
        earlier where the clip ends sooner (never before the clip's start): (<= length, D)."""
        c, s = self.index[i]
        lo, hi = self.offsets[c], self.offsets[c + 1]
        a = max(lo, min(lo + s - before, hi - length))
        return self.frames[a : min(hi, a + length)]

    def batch(self, ids: Sequence[int]) -> np.ndarray:
        """(len(ids), W, D) stacked windows."""
        return np.stack([self[int(i)] for i in ids]) if len(ids) else np.zeros((0, self.index.window, self.frames.shape[1]), self.frames.dtype)


def split_clips(
    names: Sequence[str],
    fractions: Sequence[float] = (0.8, 0.1, 0.1),
    seed: int = 0,
    holdout: str | None = None,
) -> dict[str, list[int]]:
    """Assign clips (by index) to train/val/test; seeded; never splits a clip.

    Clips whose name matches the fnmatch pattern `holdout` go to test only; the rest are
    shuffled with `seed` and cut by `fractions` (rounded; at least one training clip when
    there is any clip to train on).
    """
    if len(fractions) != 3 or any(f < 0 for f in fractions) or sum(fractions) <= 0:
        raise GraphMoGlowError(f"--split needs three non-negative fractions, got {list(fractions)}")
    fr = np.asarray(fractions, dtype=np.float64) / float(sum(fractions))
    held = [i for i, n in enumerate(names) if holdout and fnmatch.fnmatch(n, holdout)]
    held_set = set(held)
    rest = np.array([i for i in range(len(names)) if i not in held_set], dtype=np.int64)
    rest = rest[np.random.default_rng(seed).permutation(len(rest))]
    n_train = int(round(fr[0] * len(rest)))
    n_val = int(round(fr[1] * len(rest)))
    if len(rest) and fr[0] > 0:
        n_train = max(n_train, 1)
    n_val = min(n_val, len(rest) - n_train)
    out = {
        "train": sorted(rest[:n_train].tolist()),
        "val": sorted(rest[n_train : n_train + n_val].tolist()),
        "test": sorted(rest[n_train + n_val :].tolist() + held),
    }
    return out


def augmented_stats(windows: np.ndarray, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std (D,) over `windows` (N, W, D) and their augmented copies.

    The copies are what training may feed the model: mirrored, time-reversed, and both.
    Sums are taken in float64; std is floored at `STD_FLOOR`.
    """
    d = windows.shape[-1]
    total = np.zeros(d)
    total_sq = np.zeros(d)
    count = 0
    if len(windows) == 0:
        raise GraphMoGlowError("no training windows: every training clip is shorter than the window (try a smaller --window)")
    for start in range(0, len(windows), 512):  # chunks keep the float64 copies small
        x = windows[start : start + 512].astype(np.float64)
        for v in (x, mirror(x, skeleton), reverse(x), reverse(mirror(x, skeleton))):
            total += v.sum(axis=(0, 1))
            total_sq += np.square(v).sum(axis=(0, 1))
            count += v.shape[0] * v.shape[1]
    mean = total / count
    var = np.maximum(total_sq / count - mean**2, 0.0)
    return mean, np.maximum(np.sqrt(var), STD_FLOOR)


@dataclass
class SplitArrays:
    """One split as stored in ``DIR/<split>.npz`` (see docs/FORMATS.md).

    Arguments:
        clips: (N, W, D) float32 windows.
        window_clip: (N,) int64 clip of each window.
        window_start: (N,) int64 first frame of each window in its clip.
        frames: (F, D) float32 every clip, full length, concatenated.
        clip_lengths: (C,) int64.
        clip_names: (C,) str, source file stem (npz sources: stem and row).
        clip_origin: (C, 3) float64 world root (x, z, theta) at each clip's first frame.
    """

    clips: np.ndarray
    window_clip: np.ndarray
    window_start: np.ndarray
    frames: np.ndarray
    clip_lengths: np.ndarray
    clip_names: np.ndarray
    clip_origin: np.ndarray

    @classmethod
    def build(
        cls, features: Sequence[np.ndarray], names: Sequence[str], origins: Sequence[np.ndarray], window: int, overlap: float
    ) -> "SplitArrays":
        """Concatenate clips (T_i, D) and cut their windows through a `WindowIndex`."""
        d = features[0].shape[1] if len(features) else 0
        lengths = np.array([len(f) for f in features], dtype=np.int64)
        frames = np.concatenate(features).astype(np.float32) if len(features) else np.zeros((0, d), np.float32)
        index = WindowIndex(lengths, window, overlap)
        ds = WindowDataset(frames, lengths, index)
        clips = np.empty((len(index), window, d), dtype=np.float32)
        for i in range(len(index)):
            clips[i] = ds[i]
        return cls(
            clips=clips,
            window_clip=index.window_clip,
            window_start=index.window_start,
            frames=frames,
            clip_lengths=lengths,
            clip_names=np.array(list(names), dtype=str),
            clip_origin=np.array(origins, dtype=np.float64).reshape(-1, 3),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return dict(self.__dict__)


@dataclass
class PreparedData:
    """A prepared data folder, loaded lazily split by split.

    Arguments:
        root: the folder.
        meta: the parsed meta.json.
    """

    root: Path
    meta: dict
    _cache: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def skeleton(self) -> Skeleton:
        return Skeleton.from_dict(self.meta["skeleton"])

    @property
    def fps(self) -> float:
        return float(self.meta["fps"])

    @property
    def window(self) -> int:
        return int(self.meta["window"])

    @property
    def mean(self) -> np.ndarray:
        return np.asarray(self.meta["mean"], dtype=np.float32)

    @property
    def std(self) -> np.ndarray:
        return np.asarray(self.meta["std"], dtype=np.float32)

    def split(self, name: str) -> dict[str, np.ndarray]:
        """All arrays of ``<name>.npz`` (cached)."""
        if name not in SPLITS:
            raise GraphMoGlowError(f"unknown split {name!r}; splits are {', '.join(SPLITS)}")
        if name not in self._cache:
            path = self.root / f"{name}.npz"
            try:
                arrays = read_npz(path, what="prepared split (npz)")
            except FileNotFoundError:
                raise InputFileError(path, "missing (not a prepared data folder?)") from None
            self._cache[name] = check_split(path, arrays, len(self.mean), self.window)
        return self._cache[name]

    def windows(self, split: str) -> np.ndarray:
        """(N, W, D) float32 windows of a split, cm, not standardised."""
        return self.split(split)["clips"]

    def window_dataset(self, split: str, window: int | None = None, exclude: str = "") -> WindowDataset:
        """Lazy windows of a split, for training loops: the folder's (same order as
        `windows`), or windows of `window` frames cut from the same clips with the same overlap;
        without the clips whose name contains `exclude` (the out-of-content study) when given."""
        s = self.split(split)
        index = WindowIndex(s["clip_lengths"], window or self.window, float(self.meta["overlap"]))
        if exclude:
            index = index.keep_clips(self.kept_clips(split, exclude))
        return WindowDataset(s["frames"], s["clip_lengths"], index)

    def kept_clips(self, split: str, exclude: str = "") -> np.ndarray:
        """(C,) bool: the clips of `split` whose name does not contain `exclude` (every clip for "")."""
        return np.array([not (exclude and exclude in str(n)) for n in self.split(split)["clip_names"]], dtype=bool)

    def clips(self, split: str) -> list[np.ndarray]:
        """Every clip of a split at full length, [(T_i, D)] float32."""
        s = self.split(split)
        return np.split(s["frames"], np.cumsum(s["clip_lengths"])[:-1]) if len(s["clip_lengths"]) else []

    def clip_names(self, split: str) -> list[str]:
        return [str(n) for n in self.split(split)["clip_names"]]

    def clip_origins(self, split: str) -> np.ndarray:
        """(C, 3) world root (x, z, theta) at each clip's first frame."""
        return self.split(split)["clip_origin"]


def _number(meta_path: Path, meta: dict, key: str) -> float:
    v = meta[key]
    if not finite_number(v):
        raise InputFileError(meta_path, f"{key!r} is {_short(v)}, not a finite number")
    return float(v)


def _short(v: Any) -> str:
    """repr(v), cut for a one-line message."""
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _check_meta(meta_path: Path, meta: Any) -> dict:
    """`meta` if its entries are usable (skeleton, fps, window, overlap, mean, std); else `InputFileError`."""
    if not isinstance(meta, dict):
        raise InputFileError(meta_path, f"holds a JSON {type(meta).__name__}, expected an object")
    for key in ("skeleton", "fps", "window", "overlap", "mean", "std"):
        if key not in meta:
            raise InputFileError(meta_path, f"no {key!r} entry")
    try:
        skeleton = Skeleton.from_dict(meta["skeleton"])
    except (GraphMoGlowError, AttributeError, IndexError) as e:
        raise InputFileError(meta_path, f"'skeleton': {e}") from None
    if not _number(meta_path, meta, "fps") > 0:
        raise InputFileError(meta_path, f"'fps' is {_short(meta['fps'])}, expected a positive number")
    window = _number(meta_path, meta, "window")
    if window != int(window) or not 2 <= window <= 10**7:
        raise InputFileError(meta_path, f"'window' is {_short(meta['window'])}, expected a whole number of frames >= 2")
    if not 0.0 <= _number(meta_path, meta, "overlap") < 1.0:
        raise InputFileError(meta_path, f"'overlap' is {_short(meta['overlap'])}, expected a fraction in [0, 1)")
    d = skeleton.pose_dim + 3
    for key in ("mean", "std"):
        v = meta[key]
        if not isinstance(v, list) or len(v) != d or not all(finite_number(x) for x in v):
            raise InputFileError(meta_path, f"{key!r} must be a list of {d} finite numbers (3 per joint + 3 controls)")
    if min(meta["std"]) <= 0:
        raise InputFileError(meta_path, "'std' has a value <= 0")
    return meta


def _fail(path: Path, message: str) -> InputFileError:
    return InputFileError(path, f"{message} (a damaged prepared split? run graphmoglow prepare again)")


def check_split(path: Path, arrays: dict[str, np.ndarray], dim: int, window: int) -> dict[str, np.ndarray]:
    """`arrays` of ``<split>.npz`` if they agree with each other and with the folder's feature
    dimension `dim` and `window`: shapes, dtypes, lengths summing to the frames, finite values."""
    need = ("clips", "frames", "clip_lengths", "clip_names", "clip_origin")
    missing = [k for k in need if k not in arrays]
    if missing:
        raise _fail(path, f"no {', '.join(repr(k) for k in missing)} array")
    clips, frames, lengths = arrays["clips"], arrays["frames"], arrays["clip_lengths"]
    names, origin = arrays["clip_names"], arrays["clip_origin"]
    for key in ("clips", "frames", "clip_origin"):
        if arrays[key].dtype.kind != "f":
            raise _fail(path, f"{key!r} has dtype {arrays[key].dtype}, expected floats")
    if frames.ndim != 2 or (len(frames) and frames.shape[1] != dim):
        raise _fail(path, f"'frames' has shape {frames.shape}, expected (F, {dim})")
    if clips.ndim != 3 or (len(clips) and clips.shape[1:] != (window, dim)):
        raise _fail(path, f"'clips' has shape {clips.shape}, expected (N, {window}, {dim})")
    if lengths.dtype.kind not in "iu" or lengths.ndim != 1 or (lengths < 0).any():
        raise _fail(path, f"'clip_lengths' ({lengths.dtype} {lengths.shape}) is not a list of frame counts")
    if int(lengths.sum()) != len(frames):
        raise _fail(path, f"'clip_lengths' sum to {int(lengths.sum())} but 'frames' has {len(frames)}")
    if names.dtype.kind not in "US" or names.shape != lengths.shape:
        raise _fail(path, f"'clip_names' ({names.dtype} {names.shape}) does not name the {len(lengths)} clips")
    if origin.shape != (len(lengths), 3):
        raise _fail(path, f"'clip_origin' has shape {origin.shape}, expected ({len(lengths)}, 3)")
    for key in ("window_clip", "window_start"):
        if key in arrays and (arrays[key].dtype.kind not in "iu" or arrays[key].shape != (len(clips),)):
            raise _fail(path, f"{key!r} ({arrays[key].dtype} {arrays[key].shape}) does not index the {len(clips)} windows")
    for key in ("clips", "frames", "clip_origin"):
        if not np.isfinite(arrays[key]).all():
            raise _fail(path, f"{key!r} holds NaN/inf")
    return arrays


def load_prepared(root: str | Path) -> PreparedData:
    """Open a folder written by ``graphmoglow prepare``; a missing, damaged or inconsistent
    ``meta.json`` raises `InputFileError` (the splits are checked when first read)."""
    root = Path(root)
    meta_path = root / "meta.json"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GraphMoGlowError(f"{meta_path}: missing (not a prepared data folder? run graphmoglow prepare)") from None
    except json.JSONDecodeError as e:
        raise GraphMoGlowError(f"{meta_path}:{e.lineno}: malformed JSON ({e.msg})") from None
    except (OSError, UnicodeDecodeError, RecursionError) as e:
        raise InputFileError(meta_path, f"cannot read ({reason(e)})") from None
    return PreparedData(root=root, meta=_check_meta(meta_path, meta))
