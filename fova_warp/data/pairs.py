"""Which frames form a reference/source group, as the paper selects them.

- Temporal datasets (DDAD, KITTI-360): the source is the frame within the next `look_ahead`
  whose camera centre is closest to `nominal` metres from the reference's; a third view is
  the same backwards in time.
- Matterport360: every pair (i < j) of a scene whose camera centres are less than 2 m apart.

Also the pose helpers the loaders share (quaternions, 3x4 rows).
"""

from __future__ import annotations

import numpy as np


def nominal_context(
    positions: np.ndarray, nominal: float = 1.0, look_ahead: int = 5, forward: bool = True
) -> np.ndarray:
    """(N, 3) camera centres in time order -> (N,) int64 index of each frame's context, -1 if none.

    The context of frame i is the frame among i+1 .. i+look_ahead (forward) or i-look_ahead ..
    i-1 (backward) whose centre's distance to frame i's is closest to `nominal`; ties go to the
    frame nearest in time.
    """
    p = np.asarray(positions, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions: expected (N, 3), got {p.shape}")
    if look_ahead < 1:
        raise ValueError(f"look_ahead: expected >= 1, got {look_ahead}")
    n = p.shape[0]
    out = np.full(n, -1, np.int64)
    for i in range(n):
        cand = (
            np.arange(i + 1, min(n, i + 1 + look_ahead))
            if forward
            else np.arange(i - 1, max(-1, i - 1 - look_ahead), -1)
        )
        if cand.size == 0:
            continue
        err = np.abs(np.linalg.norm(p[cand] - p[i], axis=1) - nominal)
        out[i] = cand[int(np.argmin(err))]  # argmin keeps the first (nearest in time) of ties
    return out


def temporal_groups(
    positions: np.ndarray, views: int = 2, nominal: float = 1.0, look_ahead: int = 5
) -> list[list[int]]:
    """Groups [ref, forward context] (views=2) or [ref, forward, backward] (views=3) for every
    frame that has them, in time order."""
    if views not in (2, 3):
        raise ValueError(f"views: expected 2 or 3, got {views}")
    fwd = nominal_context(positions, nominal, look_ahead, forward=True)
    bwd = nominal_context(positions, nominal, look_ahead, forward=False) if views == 3 else None
    groups = []
    for i in range(len(fwd)):
        g = [i, int(fwd[i])] + ([int(bwd[i])] if bwd is not None else [])
        if min(g) >= 0:
            groups.append(g)
    return groups


def pairs_within(positions: np.ndarray, max_distance: float = 2.0, views: int = 2) -> list[list[int]]:
    """All index groups i < j (< k) whose camera centres are pairwise closer than `max_distance`."""
    p = np.asarray(positions, np.float64)
    if views not in (2, 3):
        raise ValueError(f"views: expected 2 or 3, got {views}")
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    close = d < max_distance
    out = []
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            if not close[i, j]:
                continue
            if views == 2:
                out.append([i, j])
            else:
                out.extend([i, j, k] for k in range(j + 1, len(p)) if close[i, k] and close[j, k])
    return out


def quaternion_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) (scipy's order; normalised here) -> (3, 3) rotation matrix."""
    x, y, z, w = np.asarray(q_xyzw, np.float64) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def from_3x4(values: np.ndarray) -> np.ndarray:
    """12 numbers of a row-major 3x4 [R | t] -> (4, 4)."""
    T = np.eye(4)
    T[:3] = np.asarray(values, np.float64).reshape(3, 4)
    return T
