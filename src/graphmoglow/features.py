"""World joint positions <-> MoGlow features (root-local pose + root control), and augmentation.

Conventions (used everywhere in the package; see also docs/ARCHITECTURE.md):

* Units: centimetres; time in frames of the data's fps (20 by default).
* World axes: y up, x/z on the ground.  The BVH reader expects y-up files (every file in the
  Bandai and CMU sets is); it does not convert other up axes.
* Root: the hips projected onto the ground (y = 0).  Facing angle ``theta``: the heading of
  the body about +y, from the hips and shoulders (smoothed).  ``theta = 0`` faces world +z.
* Root frame: axes (x, y, z) = (character's left, up, forward), right-handed.  A local
  vector v maps to world as ``R(theta) v`` with
  ``x_w = cos(theta) x + sin(theta) z``, ``z_w = -sin(theta) x + cos(theta) z``
  (a rotation by ``theta`` about +y; positive angular velocity turns to the left).
* Feature vector per frame, D = 3M + 3 channels (66 for 21 joints), MoGlow's order:
  ``[x0, y0, z0, x1, ..., z_{M-1}, sideways, forward, rotational]``.  The pose is every
  joint's position in the root frame of its own frame.  The control of frame t is the
  root's motion from frame t to t+1, expressed in the root frame of t: sideways (local x)
  and forward (local z) displacement in cm/frame and the change of facing angle in
  rad/frame.  A clip of T+1 world frames therefore gives T feature frames (the last world
  frame only supplies the final control).

With these definitions `to_world` is the exact inverse of the feature extraction up to
the root's starting position and heading (``origin``).
"""

from __future__ import annotations

import numpy as np

from .skeleton import Skeleton

#: Index of the first control channel for a pose of M joints is 3M; the three are:
SIDEWAYS, FORWARD, ROTATIONAL = 0, 1, 2


def n_joints_of(dim: int) -> int:
    """Joints in a feature vector of `dim` channels (3M + 3)."""
    if dim < 6 or (dim - 3) % 3:
        raise ValueError(f"feature dimension {dim} is not 3 * joints + 3")
    return (dim - 3) // 3


def split(clips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., T, 3M+3) -> pose (..., T, M, 3) and control (..., T, 3)."""
    m = n_joints_of(clips.shape[-1])
    return clips[..., : 3 * m].reshape(*clips.shape[:-1], m, 3), clips[..., 3 * m :]


def join(pose: np.ndarray, control: np.ndarray) -> np.ndarray:
    """Inverse of `split`."""
    return np.concatenate([pose.reshape(*pose.shape[:-2], -1), control], axis=-1)


def rotate_y(v: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Apply ``R(theta)`` (local -> world) to vectors v (..., 3) or ground vectors (..., 2=(x, z))."""
    c, s = np.cos(theta), np.sin(theta)
    x, z = v[..., 0], v[..., -1]
    out = v.copy()
    out[..., 0] = c * x + s * z
    out[..., -1] = -s * x + c * z
    return out


def integrate_root(control: np.ndarray, origin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Root ground position and facing angle per frame from the controls.

    Arguments:
        control: (..., T, 3) sideways, forward (cm/frame), rotational (rad/frame).
        origin: (..., 3) = (x, z, theta) of the root at frame 0; zeros by default.

    Returns:
        position (..., T, 2) as world (x, z) and theta (..., T).
    """
    batch = control.shape[:-2]
    if origin is None:
        origin = np.zeros((*batch, 3), dtype=np.float64)
    origin = np.broadcast_to(np.asarray(origin, dtype=np.float64), (*batch, 3))
    control = control.astype(np.float64)
    omega = control[..., 2]
    theta = origin[..., 2:3] + np.concatenate(
        [np.zeros((*batch, 1)), np.cumsum(omega[..., :-1], axis=-1)], axis=-1
    )
    step = rotate_y(control[..., :2], theta)  # world displacement from t to t+1
    pos = origin[..., None, :2] + np.concatenate(
        [np.zeros((*batch, 1, 2)), np.cumsum(step[..., :-1, :], axis=-2)], axis=-2
    )
    return pos, theta


def to_world(clips: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """World joint positions (..., T, M, 3) from features (..., T, 3M+3).

    The root trajectory is integrated from the controls starting at `origin`
    ((..., 3) = x, z, theta; zeros by default, i.e. the first root frame is the world frame).
    """
    pose, control = split(np.asarray(clips))
    pos, theta = integrate_root(control, origin)
    world = rotate_y(pose.astype(np.float64), theta[..., None])
    world[..., 0] += pos[..., None, 0]
    world[..., 2] += pos[..., None, 1]
    return world


def mirror(clips: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Lateral mirror image: swap left/right joints, negate every joint's lateral (x)
    coordinate (centre-line joints too), negate sideways and rotational velocity.

    ``mirror(mirror(x)) == x``, and ``to_world(mirror(x))`` is ``to_world(x)`` reflected
    in the plane x = 0 of the first root frame.
    """
    pose, control = split(np.asarray(clips))
    pose = pose[..., skeleton.mirror_permutation(), :].copy()
    pose[..., 0] *= -1
    control = control.copy()
    control[..., SIDEWAYS] *= -1
    control[..., ROTATIONAL] *= -1
    return join(pose, control)


def invert_control(control: np.ndarray) -> np.ndarray:
    """The control that undoes a step: root motion from frame t+1 back to t, in the frame of t+1.

    If ``c = (d, omega)`` moves the root by world ``R(theta) d`` and turns it by omega, the
    way back is ``-R(-omega) d`` in the new frame, turning by ``-omega``.  An involution.
    """
    omega = control[..., ROTATIONAL]
    back = -rotate_y(control[..., :2], -omega)
    return np.concatenate([back, -omega[..., None]], axis=-1)


def reverse(clips: np.ndarray, before: np.ndarray | None = None) -> np.ndarray:
    """Time reversal with the one-frame shift that reversing a forward difference needs.

    Frame t of the result is frame T-1-t of the input.  Its control must move the root from
    input frame T-1-t to T-2-t, i.e. it is the inverse of the input control of frame
    T-2-t (not of frame T-1-t, which is what merely negating the velocities would use).
    The last reversed frame (input frame 0) needs the step to the frame *before* the clip:
    `before` (..., 3) is that frame's control (the step into frame 0), taken from the data
    when the clip was cut from a longer one.  Without it the step is estimated at constant
    velocity from the clip's first control (the closest evidence; the input's last control,
    a step from the other end of the clip, would be label noise).  So
    ``reverse(reverse(x))`` is ``x`` except the last frame's control, and
    ``to_world(reverse(x), origin=end)`` is ``to_world(x)`` reversed in time, where ``end``
    is the input's last root (x, z, theta).
    """
    clips = np.asarray(clips)
    pose, control = split(clips)
    pose = pose[..., ::-1, :, :]
    inv = invert_control(control)
    last = invert_control(np.asarray(before, dtype=control.dtype))[..., None, :] if before is not None else inv[..., :1, :]
    shifted = np.concatenate([inv[..., -2::-1, :], np.broadcast_to(last, inv[..., :1, :].shape)], axis=-2)
    return join(pose, shifted).astype(clips.dtype, copy=False)


# --- world positions -> features -----------------------------------------------------------

#: Default smoothing of the facing direction: Gaussian with this sigma in seconds, applied to
#: the forward unit vector (so it is fps-independent; 5 frames at 20 fps).  Smoothing removes
#: the hips' and shoulders' swing at the step frequency from the heading, which would
#: otherwise show up as a rotational velocity oscillating every step.
FACING_SIGMA_S = 0.25


def across_pairs(skeleton: Skeleton) -> list[tuple[int, int]]:
    """The left/right pairs that span the body: both joints hang from the same centre-line joint.

    In the 21-joint presets these are the hips (1, 5; parent: the root) and the shoulders
    (13, 17; parent: neck or chest); limb joints further out have paired parents.  Read
    from the skeleton, so any layout with a pelvis and a shoulder girdle works.
    """
    paired = {i for p in skeleton.pairs for i in p}
    out = [
        (l, r)
        for l, r in skeleton.pairs
        if skeleton.parents[l] == skeleton.parents[r] and skeleton.parents[l] not in paired
    ]
    if not out:
        raise ValueError(f"skeleton {skeleton.name}: no left/right pair hangs from a centre-line joint")
    return out


def facing_angle(world: np.ndarray, skeleton: Skeleton, fps: float = 20.0, sigma_s: float = FACING_SIGMA_S) -> np.ndarray:
    """Facing angle theta (T,) in radians, unwrapped, from world positions (T, M, 3).

    The across vector (left minus right, summed over `across_pairs`) is projected onto the
    ground; forward = across x up, i.e. ``(-a_z, a_x)`` in world (x, z), normalised, smoothed
    with a Gaussian of `sigma_s` seconds (edges: nearest), renormalised;
    ``theta = atan2(f_x, f_z)`` so that theta = 0 faces +z (see the conventions above).
    """
    from scipy.ndimage import gaussian_filter1d

    across = sum(world[:, l] - world[:, r] for l, r in across_pairs(skeleton))
    fwd = np.stack([-across[:, 2], across[:, 0]], axis=-1)  # world (x, z)
    fwd /= np.maximum(np.linalg.norm(fwd, axis=-1, keepdims=True), 1e-9)
    sigma = sigma_s * fps
    if sigma > 0 and len(fwd) > 1:
        fwd = gaussian_filter1d(fwd, sigma, axis=0, mode="nearest")
        fwd /= np.maximum(np.linalg.norm(fwd, axis=-1, keepdims=True), 1e-9)
    return np.unwrap(np.arctan2(fwd[:, 0], fwd[:, 1]))


def from_world(
    world: np.ndarray, skeleton: Skeleton, fps: float = 20.0, sigma_s: float = FACING_SIGMA_S
) -> tuple[np.ndarray, np.ndarray]:
    """Features (T, 3M+3) and origin (3,) = root (x, z, theta) at frame 0 from world (T+1, M, 3).

    The root is joint 0 (the hips) projected to y = 0; heading from `facing_angle`.  Pose =
    ``R(theta_t)^-1 (p - root_t)``; control t = root step t -> t+1 in the frame of t, and
    ``theta_{t+1} - theta_t``.  ``to_world(features, origin)`` gives back ``world[:T]`` up to
    float rounding (the last world frame only supplies the last control).
    """
    world = np.asarray(world, dtype=np.float64)
    if world.ndim != 3 or world.shape[0] < 2 or world.shape[1] != skeleton.n_joints or world.shape[2] != 3:
        raise ValueError(f"world positions of shape {world.shape}; expected (T+1 >= 2, {skeleton.n_joints}, 3)")
    theta = facing_angle(world, skeleton, fps, sigma_s)
    root = world[:, 0, [0, 2]]  # ground (x, z)
    local = world.copy()
    local[..., 0] -= root[:, None, 0]
    local[..., 2] -= root[:, None, 1]
    pose = rotate_y(local, -theta[:, None])
    step = rotate_y(root[1:] - root[:-1], -theta[:-1])  # (T, 2) = (sideways, forward) cm/frame
    control = np.concatenate([step, np.diff(theta)[:, None]], axis=-1)
    origin = np.array([root[0, 0], root[0, 1], theta[0]])
    return join(pose[:-1], control), origin
