"""Small synthetic motion for the generation / render / export tests (no real data).

`walking_clips` gives features (N, T, 66) of a 21-joint figure in the Edinburgh/Bandai joint
order with a plausible rest pose (cm), legs and arms swinging, walking forward and turning.
"""

from __future__ import annotations

import numpy as np

# Root-frame rest pose (x = left, y = up, z = forward), cm.
REST = np.array([
    [0, 95, 0], [10, 90, 0], [10, 50, 2], [10, 8, -2], [10, 2, 12],
    [-10, 90, 0], [-10, 50, 2], [-10, 8, -2], [-10, 2, 12],
    [0, 110, 0], [0, 130, 0], [0, 150, 0], [0, 165, 3],
    [8, 145, 0], [18, 140, 0], [20, 112, 0], [21, 87, 2],
    [-8, 145, 0], [-18, 140, 0], [-20, 112, 0], [-21, 87, 2],
], dtype=np.float64)
LEFT_LEG, RIGHT_LEG, LEFT_ARM, RIGHT_ARM = [2, 3, 4], [6, 7, 8], [15, 16], [19, 20]


def walking_clips(n: int, t: int, rng: np.random.Generator, turn: float = 0.02) -> np.ndarray:
    """(n, t, 66) float32 features: a swinging gait, ~5 cm/frame forward, slow turns."""
    out = np.zeros((n, t, 66), dtype=np.float32)
    for i in range(n):
        phase = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(4, 7)
        frames = np.arange(t)
        swing = np.sin(2 * np.pi * frames / 20 + phase)
        pose = np.broadcast_to(REST, (t, 21, 3)).copy()
        for joints, sign in ((LEFT_LEG, 1), (RIGHT_LEG, -1), (LEFT_ARM, -0.6), (RIGHT_ARM, 0.6)):
            pose[:, joints, 2] += sign * 12 * swing[:, None]
        pose += rng.normal(scale=0.3, size=pose.shape)
        control = np.stack([
            rng.normal(scale=0.1, size=t),
            speed + 0.5 * np.cos(4 * np.pi * frames / 20 + phase),
            turn * np.sin(2 * np.pi * frames / 60 + phase),
        ], axis=1)
        out[i] = np.concatenate([pose.reshape(t, 63), control], axis=1)
    return out
