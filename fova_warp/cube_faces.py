"""The cube map's face table (docs/conventions.md), in plain Python so that every layer may read
it: the torch cameras (`cameras/cube.py`) and the networks' cube padding (`nets/padding.py`, which
may not reach Warp) take it from here.
"""

from __future__ import annotations

__all__ = ["FACE_AXES"]

# Rows: image x, image y, optical axis of each face in camera coordinates; faces +X, -X, +Y, -Y,
# +Z, -Z. Floats, so that a table derived from it (nets/padding.py's RELEASE_FACE_AXES) keeps the
# floats it has always held.
FACE_AXES = (
    ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),
    ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)),
    ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)),
    ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
)
