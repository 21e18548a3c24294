"""BVH motion files: reading, writing, rotation-aware resampling and forward kinematics.

This is the bottom of the data pipeline (``graphmoglow prepare`` reads BVH through it, the
export command writes BVH through it).  A `BvhMotion` keeps the file's structure as plain
arrays: the joint tree, each joint's OFFSET and CHANNELS, the End Sites and the raw MOTION
values.  `BvhMotion.world_positions` turns it into world joint positions in float64 (the
rotation maths, FK and resampling: `graphmoglow.io.kinematics`).

Conventions honoured (BVH has several dialects; these are the ones real files need):

* Any number and order of channels per joint.  Rotation channels are Euler angles in
  degrees, applied *intrinsically in the order listed*: channels ``Zrotation Xrotation
  Yrotation`` give the local rotation ``Rz @ Rx @ Ry``.
* Position channels *replace* the matching component of the joint's OFFSET (the Bandai
  files carry six channels on every joint, the root included; adding them to the OFFSET
  would double every bone).  Components without a position channel keep the OFFSET value.
* Forward kinematics: ``G_j = G_parent @ R_j`` and ``p_j = p_parent + G_parent @ t_j``
  with ``t_j`` the (replaced) offset, so bone lengths are exactly the offsets' lengths.
* Resampling (e.g. 30 -> 20 fps) interpolates the *local rotations* by slerp and the
  translations linearly, then runs FK: bone lengths stay exact, unlike interpolating
  world positions.

Units are whatever the file uses; `guess_scale_to_cm` recognises CMU ASF units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputFileError
# The rotation maths (re-exported: these names are importable from here, as before).
from .kinematics import axis_rotation, forward_kinematics, resample_local, resample_times, slerp  # noqa: F401

#: CMU ASF/AMC length unit in centimetres ((1 / 0.45) * 2.54 / 100 m = 0.056444 m).
CMU_UNIT_CM = 0.056444 * 100.0

#: Longest frame time (s) a BVH file may declare (1 fps; motion capture runs at 24-480 fps).
MAX_FRAME_TIME_S = 1.0

_CHANNEL_NAMES = {
    f"{axis}{kind}".lower(): f"{axis}{kind}"
    for axis in "XYZ"
    for kind in ("position", "rotation")
}


@dataclass
class BvhMotion:
    """The contents of one BVH file.

    Arguments:
        names: joint names in file order (ROOT first; End Sites are not joints).
        parents: parent index per joint, -1 for the root; parents precede children.
        offsets: (J, 3) float64 OFFSET of each joint, file units.
        channels: per joint, its channel names in file order (e.g. ``("Xposition", ...)``).
        end_sites: joint index -> (3,) OFFSET of the End Site hanging from that joint.
        frame_time: seconds per frame.
        values: (F, C) float64 MOTION values, C = total channel count, file order.
        path: the file it was read from ("" if built in memory), used in messages.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)
    frame_time: float = 1.0 / 30.0
    values: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    path: str = ""

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def channel_slices(self) -> list[slice]:
        """Columns of `values` owned by each joint."""
        out, start = [], 0
        for ch in self.channels:
            out.append(slice(start, start + len(ch)))
            start += len(ch)
        return out

    def local_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Local rotation matrices (F, J, 3, 3) and translations (F, J, 3), float64."""
        f, j = self.n_frames, len(self.names)
        rot = np.broadcast_to(np.eye(3), (f, j, 3, 3)).copy()
        trans = np.broadcast_to(self.offsets.astype(np.float64), (f, j, 3)).copy()
        for k, (sl, chans) in enumerate(zip(self.channel_slices(), self.channels)):
            block = self.values[:, sl]
            r = None
            for c, name in enumerate(chans):
                axis = "XYZ".index(name[0])
                if name.endswith("position"):
                    trans[:, k, axis] = block[:, c]
                else:
                    m = axis_rotation(axis, np.radians(block[:, c]))
                    r = m if r is None else r @ m  # intrinsic: right-multiply in listed order
            if r is not None:
                rot[:, k] = r
        return rot, trans

    def world_positions(self, fps: float | None = None, scale: float = 1.0) -> np.ndarray:
        """World positions (F', J, 3) float64 of every joint, in file units times `scale`.

        With `fps` set and different from the file's, the local rotations are slerped and
        translations interpolated linearly to the new frame times before FK.
        """
        rot, trans = self.local_transforms()
        if fps is not None and not math.isclose(fps, self.fps, rel_tol=1e-4):
            rot, trans = resample_local(rot, trans, self.fps, fps)
        return forward_kinematics(rot, trans, self.parents) * scale


# --- reading -----------------------------------------------------------------------------


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with their 1-based line numbers."""

    def __init__(self, path: str, lines: list[str], start: int, stop: int):
        self.path = path
        self.items: list[tuple[str, int]] = []
        for n in range(start, stop):
            self.items.extend((tok, n + 1) for tok in lines[n].split())
        self.pos = 0
        self.last_line = stop

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def line(self) -> int:
        return self.items[self.pos][1] if self.pos < len(self.items) else self.last_line

    def take(self, expected: str | None = None, what: str | None = None) -> str:
        """Next token; it must equal `expected` if given (`what` only names it in errors)."""
        if self.pos >= len(self.items):
            raise InputFileError(
                self.path, f"HIERARCHY ends early (expected {expected or what or 'more'})", self.last_line
            )
        tok, line = self.items[self.pos]
        if expected is not None and tok.lower() != expected.lower():
            raise InputFileError(self.path, f"expected {expected!r}, found {tok!r}", line)
        self.pos += 1
        return tok

    def number(self, what: str) -> float:
        line = self.line()
        tok = self.take(what=what)
        try:
            v = float(tok)
        except ValueError:
            raise InputFileError(self.path, f"{what}: {tok!r} is not a number", line) from None
        if not math.isfinite(v):
            raise InputFileError(self.path, f"{what}: {tok!r} is not finite", line)
        return v


class _Hierarchy:
    """The joint tree of a HIERARCHY section, read from its tokens by `joint` (one call per
    joint, children recursively): names, parents, OFFSETs and CHANNELS in file order, and
    the End Sites."""

    def __init__(self, tokens: _Tokens):
        self.tokens, self.path = tokens, tokens.path
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float]] = []
        self.channels: list[tuple[str, ...]] = []
        self.end_sites: dict[int, np.ndarray] = {}

    def offset(self) -> list[float]:
        self.tokens.take("OFFSET")
        return [self.tokens.number("OFFSET") for _ in range(3)]

    def channel_list(self, name: str) -> tuple[str, ...]:
        """The channels of joint `name` from its CHANNELS line (none without one)."""
        tokens = self.tokens
        if (tokens.peek() or "").upper() != "CHANNELS":
            return ()
        tokens.take()
        cline = tokens.line()
        n = tokens.number("CHANNELS count")
        if n != int(n) or n < 0:
            raise InputFileError(self.path, f"bad CHANNELS count {n}", cline)
        got = []
        for _ in range(int(n)):
            cline = tokens.line()
            c = tokens.take(what="channel name")
            if c.lower() not in _CHANNEL_NAMES:
                raise InputFileError(self.path, f"unknown channel {c!r} on joint {name!r}", cline)
            got.append(_CHANNEL_NAMES[c.lower()])
        return tuple(got)

    def joint(self, parent: int) -> None:
        """The joint whose name comes next, child of `parent`, up to its closing brace."""
        tokens = self.tokens
        line = tokens.line()
        name = tokens.take(what="joint name")
        if name in self.names:
            raise InputFileError(self.path, f"duplicate joint name {name!r}", line)
        k = len(self.names)
        self.names.append(name)
        self.parents.append(parent)
        tokens.take("{")
        self.offsets.append(self.offset())
        self.channels.append(self.channel_list(name))
        while True:
            tok = tokens.peek()
            if tok is None:
                tokens.take("}")
            up = tok.upper()
            if up == "}":
                tokens.take()
                return
            if up == "JOINT":
                tokens.take()
                self.joint(k)
            elif up == "END":
                tokens.take()
                tokens.take("Site")
                tokens.take("{")
                self.end_sites[k] = np.array(self.offset(), dtype=np.float64)
                tokens.take("}")
            else:
                raise InputFileError(self.path, f"unexpected {tok!r} in joint {name!r}", tokens.line())


def read_bvh(path: str | Path) -> BvhMotion:
    """Parse a BVH file; malformed content raises `InputFileError` naming file and line."""
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputFileError(path, f"cannot read: {e.strerror or e}") from None
    return parse_bvh(text, path)


def parse_bvh(text: str, path: str = "<string>") -> BvhMotion:
    """Parse BVH text (see `read_bvh`)."""
    lines = text.splitlines()
    first = next((n for n, l in enumerate(lines) if l.strip()), None)
    if first is None or lines[first].split()[0].upper() != "HIERARCHY":
        raise InputFileError(path, "missing HIERARCHY (not a BVH file?)", (first or 0) + 1)
    motion_line = next((n for n in range(first, len(lines)) if lines[n].strip().upper() == "MOTION"), None)
    if motion_line is None:
        raise InputFileError(path, "missing MOTION section", len(lines))

    tokens = _Tokens(path, lines, first + 1, motion_line)
    tree = _Hierarchy(tokens)
    tokens.take("ROOT")
    tree.joint(-1)
    if tokens.peek() is not None:
        raise InputFileError(path, f"unexpected {tokens.peek()!r} after the ROOT joint (only one ROOT is supported)", tokens.line())

    n_channels = sum(len(c) for c in tree.channels)
    frames, frame_time, data_line = _motion_header(path, lines, motion_line)
    values = _motion_values(path, lines, data_line, frames, n_channels)
    return BvhMotion(
        names=tuple(tree.names),
        parents=tuple(tree.parents),
        offsets=np.array(tree.offsets, dtype=np.float64).reshape(-1, 3),
        channels=tuple(tree.channels),
        end_sites=tree.end_sites,
        frame_time=frame_time,
        values=values,
        path=path,
    )


def _motion_header(path: str, lines: list[str], motion_line: int) -> tuple[int, float, int]:
    """(frame count, frame time, index of the first data line) from the MOTION header."""
    n = motion_line + 1
    fields: dict[str, tuple[str, int]] = {}
    while n < len(lines) and len(fields) < 2:
        l = lines[n].strip()
        n += 1
        if not l:
            continue
        key, _, val = l.partition(":")
        key = " ".join(key.split()).lower()
        if key not in ("frames", "frame time"):
            raise InputFileError(path, f"expected 'Frames:' and 'Frame Time:' after MOTION, found {l[:40]!r}", n)
        fields[key] = (val.strip(), n)
    for key in ("frames", "frame time"):
        if key not in fields:
            raise InputFileError(path, f"truncated MOTION block: no '{key.title()}:' line", len(lines))
    (fv, fl), (tv, tl) = fields["frames"], fields["frame time"]
    try:
        frames = int(fv)
    except ValueError:
        raise InputFileError(path, f"Frames: {fv!r} is not an integer", fl) from None
    if frames <= 0:
        raise InputFileError(path, f"zero frames (Frames: {frames})", fl)
    try:
        frame_time = float(tv)
    except ValueError:
        raise InputFileError(path, f"Frame Time: {tv!r} is not a number", tl) from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise InputFileError(path, f"Frame Time: {tv!r} must be a positive number of seconds", tl)
    if frame_time > MAX_FRAME_TIME_S:
        # Resampling such a clip to 20 fps would ask for an absurd number of frames.
        raise InputFileError(path, f"Frame Time: {tv!r} s is not a plausible frame time (at most {MAX_FRAME_TIME_S:g} s)", tl)
    return frames, frame_time, n


def _motion_values(path: str, lines: list[str], start: int, frames: int, n_channels: int) -> np.ndarray:
    """(frames, n_channels) float64 from the data lines, checking every line."""
    stop = len(lines)
    while stop > start and not lines[stop - 1].strip():
        stop -= 1  # trailing blank lines are harmless
    data = lines[start:stop]
    if len(data) < frames:
        raise InputFileError(
            path, f"truncated MOTION block: Frames: {frames} but only {len(data)} frame lines", stop or 1
        )
    if len(data) > frames:
        raise InputFileError(path, f"more frame lines than Frames: {frames}", start + frames + 1)
    counts = [len(l.split()) for l in data]
    for i, c in enumerate(counts):
        if c != n_channels:
            raise InputFileError(path, f"frame line has {c} values, expected {n_channels} (one per channel)", start + i + 1)
    try:
        # One C-level conversion of the whole block; the slow per-line path runs only on error.
        values = np.array(" ".join(data).split(), dtype=np.float64).reshape(frames, n_channels)
    except ValueError:
        for i, l in enumerate(data):
            for tok in l.split():
                try:
                    float(tok)
                except ValueError:
                    raise InputFileError(path, f"non-numeric value {tok!r}", start + i + 1) from None
        raise
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.argwhere(bad)[0, 0])
        tok = next(t for t in data[i].split() if not math.isfinite(float(t)))
        raise InputFileError(path, f"value {tok!r} is not finite", start + i + 1)
    return values


# --- writing -----------------------------------------------------------------------------


def format_bvh(motion: BvhMotion, precision: int = 17) -> str:
    """BVH text of `motion`; `precision` significant digits (17 reproduces float64 exactly)."""
    children: dict[int, list[int]] = {k: [] for k in range(len(motion.names))}
    for k, p in enumerate(motion.parents):
        if p >= 0:
            children[p].append(k)
    fmt = f"{{:.{precision}g}}"
    out = ["HIERARCHY"]

    def emit(k: int, depth: int) -> None:
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if motion.parents[k] < 0 else 'JOINT'} {motion.names[k]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(fmt.format(v) for v in motion.offsets[k]))
        if motion.channels[k]:
            out.append(f"{ind}\tCHANNELS {len(motion.channels[k])} " + " ".join(motion.channels[k]))
        for c in children[k]:
            emit(c, depth + 1)
        if k in motion.end_sites:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET " + " ".join(fmt.format(v) for v in motion.end_sites[k]))
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.n_frames}")
    out.append(f"Frame Time: {motion.frame_time!r}")
    row = " ".join([f"%.{precision}g"] * motion.values.shape[1])
    out.extend(row % tuple(r) for r in motion.values.tolist())
    return "\n".join(out) + "\n"


def write_bvh(path: str | Path, motion: BvhMotion, precision: int = 17) -> None:
    """Write `motion` as a BVH file (atomically: an existing file survives a failure)."""
    if motion.n_frames == 0:
        raise InputFileError(path, "refusing to write a BVH file with zero frames")
    if motion.values.shape[1] != sum(len(c) for c in motion.channels):
        raise ValueError("values do not have one column per channel")
    text = format_bvh(motion, precision)
    with atomic_path(path) as tmp:
        tmp.write_text(text)


# --- units -------------------------------------------------------------------------------


def guess_scale_to_cm(leg_length: float) -> float:
    """Factor that brings a file's lengths to cm, judged from the thigh + shin length.

    An adult's hip-to-ankle length is 70-100 cm; in CMU ASF units (5.6444 cm) it is about
    13-16.  Below 30 units the file is taken to be in CMU units, otherwise already in cm.
    """
    return CMU_UNIT_CM if leg_length < 30.0 else 1.0
