"""Direction math of the two canonical representations, ERP and cube map, as `wp.func`s.

Conventions (docs/conventions.md): OpenCV camera axes; normalised coordinates as grid_sample with
align_corners=False; ERP u = lon/pi, v = 2*theta/pi - 1 with row 0 looking up (-y); cube faces
+X, -X, +Y, -Y, +Z, -Z, each an upright 90 degree pinhole view. Every function is generic over
float32/float64 so the tests can run the same code in float64. Texel indices are integers with
texel centres at integer coordinates.
"""

from __future__ import annotations

from typing import Any

import warp as wp

NUM_FACES = wp.constant(6)


@wp.func
def vec3_like(s: Any, x: Any, y: Any, z: Any):
    return wp.vector(type(s)(x), type(s)(y), type(s)(z), length=3, dtype=type(s))


@wp.func
def vec2_like(s: Any, x: Any, y: Any):
    return wp.vector(type(s)(x), type(s)(y), length=2, dtype=type(s))


# ---------------------------------------------------------------------------------------- ERP


@wp.func
def erp_dir_to_uv(d: Any):
    """Unit-free direction -> normalised ERP (u, v); u in [-1, 1), v in [-1, 1]."""
    one = type(d[0])(1.0)
    lon = wp.atan2(d[0], d[2])
    # the polar angle as an atan2, not acos(-y / r): acos loses half its digits near the poles,
    # where ERP texels are narrowest
    theta = wp.atan2(wp.sqrt(d[0] * d[0] + d[2] * d[2]), -d[1])
    pi = type(d[0])(wp.pi)
    u = lon / pi
    if u >= one:  # atan2 may return +pi; the meridian belongs to u = -1
        u = u - type(d[0])(2.0)
    return vec2_like(d[0], u, type(d[0])(2.0) * theta / pi - one)


@wp.func
def erp_uv_to_dir(uv: Any):
    """Normalised ERP (u, v) -> unit direction."""
    pi = type(uv[0])(wp.pi)
    lon = uv[0] * pi
    theta = (uv[1] + type(uv[0])(1.0)) * type(uv[0])(0.5) * pi
    s = wp.sin(theta)
    return vec3_like(uv[0], s * wp.sin(lon), -wp.cos(theta), s * wp.cos(lon))


@wp.func
def erp_wrap_texel(x: int, y: int, w: int, h: int):
    """Integer ERP texel (x, y), possibly one past a border -> the texel that holds its data.

    Longitude wraps; a row beyond the top or bottom continues across the pole (row mirrored,
    longitude shifted by half the width, which must be even).
    """
    xx = x
    yy = y
    if yy < 0:
        yy = -1 - yy
        xx = xx + w / 2
    elif yy >= h:
        yy = 2 * h - 1 - yy
        xx = xx + w / 2
    # the samplers' taps are at most one width out: two compares instead of two modulos
    if xx < 0:
        xx = xx + w
    elif xx >= w:
        xx = xx - w
    if xx < 0 or xx >= w:
        xx = ((xx % w) + w) % w
    return xx, yy


# --------------------------------------------------------------------------------------- cube


@wp.func
def cube_face_axes(face: int, s: Any):
    """(image x, image y, optical axis) of a face, as columns of its face->camera rotation."""
    zero = type(s)(0.0)
    one = type(s)(1.0)
    ex = vec3_like(s, one, zero, zero)
    ey = vec3_like(s, zero, one, zero)
    ez = vec3_like(s, zero, zero, one)
    if face == 0:
        return -ez, ey, ex
    if face == 1:
        return ez, ey, -ex
    if face == 2:
        return ex, -ez, ey
    if face == 3:
        return ex, ez, -ey
    if face == 4:
        return ex, ey, ez
    return -ex, ey, -ez


@wp.func
def cube_face_of(d: Any):
    """Face whose axis is closest to direction d; ties go to the lowest face index."""
    ax = wp.abs(d[0])
    ay = wp.abs(d[1])
    az = wp.abs(d[2])
    zero = type(d[0])(0.0)
    if ax >= ay and ax >= az:
        if d[0] >= zero:
            return 0
        return 1
    if ay >= az:
        if d[1] >= zero:
            return 2
        return 3
    if d[2] >= zero:
        return 4
    return 5


@wp.func
def cube_dir_to_face_uv(d: Any):
    """Direction -> (face, normalised face coordinates (a, b) in [-1, 1])."""
    face = cube_face_of(d)
    fx, fy, fz = cube_face_axes(face, d[0])
    z = wp.dot(d, fz)
    return face, vec2_like(d[0], wp.dot(d, fx) / z, wp.dot(d, fy) / z)


@wp.func
def cube_face_uv_to_dir(face: int, ab: Any):
    """(face, normalised face coordinates) -> unit direction."""
    fx, fy, fz = cube_face_axes(face, ab[0])
    return wp.normalize(ab[0] * fx + ab[1] * fy + fz)


@wp.func
def cube_texel_to_dir(face: int, x: int, y: int, w: int, s: Any):
    """Centre of texel (x, y) of `face` (possibly on the extended face plane) -> direction."""
    two = type(s)(2.0)
    ww = type(s)(w)
    a = (two * type(s)(x) + type(s)(1.0)) / ww - type(s)(1.0)
    b = (two * type(s)(y) + type(s)(1.0)) / ww - type(s)(1.0)
    fx, fy, fz = cube_face_axes(face, s)
    return a * fx + b * fy + fz


@wp.func
def cube_nearest_texel(face: int, ab: Any, w: int):
    """Texel of `face` containing normalised face point ab (clamped into the face)."""
    half = type(ab[0])(0.5)
    ww = type(ab[0])(w)
    x = int(wp.floor((ab[0] + type(ab[0])(1.0)) * half * ww))
    y = int(wp.floor((ab[1] + type(ab[0])(1.0)) * half * ww))
    return wp.clamp(x, 0, w - 1), wp.clamp(y, 0, w - 1)


@wp.func
def cube_wrap_edge_texel(face: int, x: int, y: int, w: int, s: Any):
    """Texel one step past a single face edge -> the adjacent texel on the neighbouring face.

    Going through the extended face plane and taking the nearest texel of the neighbour lands
    exactly on the neighbour's edge texel (the shift is under half a texel), so the map is an
    integer permutation of edge texels.
    """
    d = cube_texel_to_dir(face, x, y, w, s)
    f2, ab = cube_dir_to_face_uv(d)
    x2, y2 = cube_nearest_texel(f2, ab, w)
    return f2, x2, y2


@wp.func
def cube_tap(face: int, x: int, y: int, w: int, s: Any):
    """Resolve a bilinear tap of `face` that may lie one texel off the face.

    Returns two texels (f1, x1, y1), (f2, x2, y2) whose mean holds the tap's value: the same
    texel twice on the face or past one edge; past a corner (where three faces meet and no
    texel exists) the two texels adjacent to the corner on the neighbouring faces.
    """
    inx = x >= 0 and x < w
    iny = y >= 0 and y < w
    if inx and iny:
        return face, x, y, face, x, y
    if inx or iny:
        f1, x1, y1 = cube_wrap_edge_texel(face, x, y, w, s)
        return f1, x1, y1, f1, x1, y1
    fa, xa, ya = cube_wrap_edge_texel(face, wp.clamp(x, 0, w - 1), y, w, s)
    fb, xb, yb = cube_wrap_edge_texel(face, x, wp.clamp(y, 0, w - 1), w, s)
    return fa, xa, ya, fb, xb, yb
