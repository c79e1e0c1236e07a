"""Projection and tap helpers the sweep kernels share (wp.funcs: reference rays, a point's bilinear
taps in a source's ERP or cube grid, the seen-by-a-source test over a launch's `SourceGrid`, the
culled-face write), the generic and pixel kernels' dtype overloads (`declare_sweep_overloads`) and
the op's per-call geometry preparation (`geometry_kernel`).
"""

from __future__ import annotations

import functools
from typing import Any

import warp as wp

from .. import spherical as sph

# Backward passes are hand-written scatter kernels, so no adjoint code is generated here.
wp.set_module_options({"enable_backward": False})

vec8i = wp.types.vector(length=8, dtype=wp.int32)

# A point closer than this to a source's centre has no direction there: that source does not see it.
MIN_SOURCE_RANGE = wp.constant(1.0e-6)

# The sweep's geometry (reference rays, hypotheses, poses, the projection into the sources up to
# the texel coordinates) is float64 whatever the features' dtype; only the bilinear weights come
# out in the compute dtype. In float32 a point near a source's pole, where ERP columns are
# narrowest, loses about 8 of its 24 bits in the rotation, and a float32 texel coordinate alone
# rounds the weights by up to half an ulp of a few hundred texels: together about 1e-3 of the
# volume's largest value (bench/RESULTS.md). The features and their sums stay in the compute dtype.


@wp.func
def compute_unit(x: wp.float16) -> wp.float32:
    """1 in the compute dtype of a feature value x: float32 for float16 features."""
    return wp.float32(1.0)


@wp.func
def compute_unit(x: wp.float32) -> wp.float32:  # noqa: F811 (a Warp overload)
    """1 in the compute dtype of a float32 feature value."""
    return wp.float32(1.0)


@wp.func
def compute_unit(x: wp.float64) -> wp.float64:  # noqa: F811 (a Warp overload)
    """1 in the compute dtype of a float64 feature value."""
    return wp.float64(1.0)


@wp.func
def weights_like(s: Any, w: Any):
    """Bilinear weights w (float64) in the scalar type of s."""
    return wp.vector(type(s)(w[0]), type(s)(w[1]), type(s)(w[2]), type(s)(w[3]), length=4, dtype=type(s))


@wp.func
def ref_ray(cube: int, face: int, x: int, y: int, width: int, height: int, s: Any):
    """Unit direction through the centre of reference texel (x, y) of `face` (ERP: face 0)."""
    if cube != 0:
        return wp.normalize(sph.cube_texel_to_dir(face, x, y, width, s))
    one = type(s)(1.0)
    two = type(s)(2.0)
    u = (two * type(s)(x) + one) / type(s)(width) - one
    v = (two * type(s)(y) + one) / type(s)(height) - one
    return sph.erp_uv_to_dir(sph.vec2_like(s, u, v))


@wp.func
def bilinear_taps(px: Any, py: Any):
    """Continuous texel coordinates -> (x0, y0, weights): weights[k] is the bilinear weight of the
    tap (x0 + k % 2, y0 + k // 2), k in 0..3."""
    one = type(px)(1.0)
    fx = wp.floor(px)
    fy = wp.floor(py)
    ax = px - fx
    ay = py - fy
    weights = wp.vector((one - ax) * (one - ay), ax * (one - ay), (one - ax) * ay, ax * ay, length=4, dtype=type(px))
    return int(fx), int(fy), weights


@wp.func
def source_taps(cube: int, q: Any, width: int, height: int):
    """Bilinear taps of source-frame point q (non-zero) in a width x height ERP or cube grid.

    Returns (faces, texels, weights, corner): tap k in 0..3 is (x0 + k % 2, y0 + k // 2) with
    weight weights[k]; its value is the mean of texels k and k + 4 (the same texel except where a
    cube tap falls past a face corner), `corner` says whether any tap needs both.
    """
    s = q[0]
    zero = type(s)(0.0)
    one = type(s)(1.0)
    half = type(s)(0.5)
    face = int(0)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    px = zero
    py = zero
    if cube != 0:
        f, ab = sph.cube_dir_to_face_uv(q)
        face = f
        hi = type(s)(width) - half
        px = wp.clamp((ab[0] + one) * half * type(s)(width) - half, -half, hi)
        py = wp.clamp((ab[1] + one) * half * type(s)(width) - half, -half, hi)
    else:
        uv = sph.erp_dir_to_uv(q)
        px = wp.clamp((uv[0] + one) * half * type(s)(width) - half, -half, type(s)(width) - half)
        py = wp.clamp((uv[1] + one) * half * type(s)(height) - half, -half, type(s)(height) - half)
    x0, y0, weights = bilinear_taps(px, py)
    faces = vec8i()
    texels = vec8i()
    corner = bool(False)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for k in range(4):
        tx = x0 + k % 2
        ty = y0 + k / 2
        if cube != 0:
            f1, x1, y1, f2, x2, y2 = sph.cube_tap(face, tx, ty, width, s)
            faces[k] = f1
            texels[k] = y1 * width + x1
            faces[k + 4] = f2
            texels[k + 4] = y2 * width + x2
            if f1 != f2 or x1 != x2 or y1 != y2:
                corner = True
        else:
            xx, yy = sph.erp_wrap_texel(tx, ty, width, height)
            faces[k] = 0
            texels[k] = yy * width + xx
            faces[k + 4] = 0
            texels[k + 4] = yy * width + xx
    return faces, texels, weights, corner


@wp.func
def view_taps(
    cube: int,
    rot: Any,
    trans: Any,
    point: Any,
    width: int,
    height: int,
    src_valid: wp.array2d(dtype=wp.uint8),
    row: int,
    has_valid: int,
    s: Any,
):
    """Project `point` (float64, as rot and trans) into one source; -> (seen, faces, texels,
    weights in the scalar type of s, corner)."""
    q = rot * point + trans
    r = wp.length(q)
    # A non-finite point (a bad pose or distance, which the op rejects after queuing the CUDA
    # kernels) is unseen too: its taps must stay on the grid whatever a compiler makes of NaN.
    seen = r > type(point[0])(MIN_SOURCE_RANGE) and wp.isfinite(r)
    if not seen:
        # Any direction keeps the tap arithmetic finite; the taps are never read.
        q = sph.vec3_like(point[0], 0.0, 0.0, 1.0)
    faces, texels, weights, corner = source_taps(cube, q, width, height)
    if has_valid != 0 and seen:
        for k in range(8):
            if src_valid[row + faces[k], texels[k]] == wp.uint8(0):
                seen = False
    return seen, faces, texels, weights_like(s, weights), corner


@wp.func
def tap_sample(src: wp.array3d(dtype=Any), row: int, c: int, faces: vec8i, texels: vec8i, w: Any, corner: bool):
    """Bilinear value of channel c of the source whose first face row is `row`."""
    s = w[0]
    v = (
        w[0] * type(s)(src[row + faces[0], c, texels[0]])
        + w[1] * type(s)(src[row + faces[1], c, texels[1]])
        + w[2] * type(s)(src[row + faces[2], c, texels[2]])
        + w[3] * type(s)(src[row + faces[3], c, texels[3]])
    )
    if corner:
        v2 = (
            w[0] * type(s)(src[row + faces[4], c, texels[4]])
            + w[1] * type(s)(src[row + faces[5], c, texels[5]])
            + w[2] * type(s)(src[row + faces[6], c, texels[6]])
            + w[3] * type(s)(src[row + faces[7], c, texels[7]])
        )
        v = (v + v2) * type(s)(0.5)
    return v


@wp.func
def tap_scatter(
    grad: wp.array3d(dtype=Any),
    row: int,
    c: int,
    faces: vec8i,
    texels: vec8i,
    w: Any,
    corner: bool,
    g: Any,
):
    """Adjoint of `tap_sample`: add g * d(sample)/d(texel) into `grad`."""
    if corner:
        h = g * type(g)(0.5)
        for k in range(8):
            wp.atomic_add(grad, row + faces[k], c, texels[k], h * w[k % 4])
    else:
        for k in range(4):
            wp.atomic_add(grad, row + faces[k], c, texels[k], g * w[k])


@wp.func
def face_count(cube: int):
    """Faces of an image: 6 for a cube map, 1 for an ERP."""
    if cube != 0:
        return 6
    return 1


@wp.struct
class SourceGrid:
    """What every projection of a launch into its sources shares: the representation (cube != 0:
    cube maps, else ERP), the grid's width and height, the sources per sample, the faces per
    image and whether a source-validity mask comes (has_valid != 0)."""

    cube: int
    width: int
    height: int
    num_views: int
    num_faces: int
    has_valid: int


@wp.func
def source_grid(cube: int, width: int, height: int, num_views: int, has_valid: int):
    """The `SourceGrid` of a sweep launch's scalar arguments."""
    grid = SourceGrid()
    grid.cube = cube
    grid.width = width
    grid.height = height
    grid.num_views = num_views
    grid.num_faces = face_count(cube)
    grid.has_valid = has_valid
    return grid


@wp.func
def reference_ray(grid: SourceGrid, f: int, p: int):
    """`ref_ray` through reference pixel p (row-major) of face f, in float64 (the geometry's dtype)."""
    return ref_ray(grid.cube, f, p % grid.width, p / grid.width, grid.width, grid.height, wp.float64(0.0))


@wp.func
def source_view_taps(
    grid: SourceGrid,
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    src_valid: wp.array2d(dtype=wp.uint8),
    point: Any,
    b: int,
    v: int,
    s: Any,
):
    """`view_taps` of source v of sample b (poses rot/trans[b * V + v]) -> (that source's first
    face row, seen, faces, texels, weights in the scalar type of s, corner)."""
    bv = b * grid.num_views + v
    srow = bv * grid.num_faces
    seen, faces, texels, w, corner = view_taps(
        grid.cube, rot[bv], trans[bv], point, grid.width, grid.height, src_valid, srow, grid.has_valid, s
    )
    return srow, seen, faces, texels, w, corner


@wp.func
def count_seen(
    grid: SourceGrid,
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    src_valid: wp.array2d(dtype=wp.uint8),
    point: Any,
    b: int,
):
    """How many of sample b's sources see `point`."""
    n = int(0)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for v in range(grid.num_views):
        srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, point[0])
        if seen:
            n += 1
    return n


@wp.func
def unflatten(i: int, npix: int, num_d: int, num_faces: int):
    """Thread index -> (b, f, d, p); pixels vary fastest so a warp reads neighbouring texels."""
    p = i % npix
    r = i / npix
    d = r % num_d
    r = r / num_d
    return r / num_faces, r % num_faces, d, p


@wp.func
def culled(ref_faces: wp.array(dtype=wp.uint8), has_faces: int, rrow: int):
    """Whether the reference face of this row is skipped (cube face culling)."""
    if has_faces == 0:
        return False
    return ref_faces[rrow] == wp.uint8(0)


@wp.func
def write_culled(
    out: wp.array4d(dtype=Any), valid: wp.array3d(dtype=wp.uint8), b: int, f: int, d: int, p: int, num_views: int,
    num_faces: int, per_view: int,
):  # fmt: skip
    """A culled face's output: zero and unseen, for every output row of this (b, f)."""
    rows = 1
    if per_view != 0:
        rows = num_views
    for v in range(rows):
        orow = b * num_faces + f
        if per_view != 0:
            orow = (b * num_views + v) * num_faces + f
        valid[orow, d, p] = wp.uint8(0)
        for g in range(out.shape[1]):
            out[orow, g, d, p] = out.dtype(0.0)


def declare_sweep_overloads(forward: tuple[wp.Kernel, ...], backward: tuple[wp.Kernel, ...]) -> None:
    """The float16, float32 and float64 overloads of sweep kernels whose arguments are those of
    `sweep_gwc_fwd` (forward) or `sweep_gwc_bwd` (backward): the geometry (poses, distances) is
    float64 throughout; float16 features accumulate in float32, so their gradient buffers are float32."""
    for feat, comp in ((wp.float16, wp.float32), (wp.float32, wp.float32), (wp.float64, wp.float64)):
        common = {
            "ref": wp.array3d(dtype=feat),
            "src": wp.array3d(dtype=feat),
            "rot": wp.array(dtype=wp.mat33d),
            "trans": wp.array(dtype=wp.vec3d),
            "distances": wp.array4d(dtype=wp.float64),
        }
        for kernel in forward:
            wp.overload(kernel, {**common, "out": wp.array4d(dtype=feat)})
        for kernel in backward:
            wp.overload(
                kernel,
                {
                    **common,
                    "grad_out": wp.array4d(dtype=feat),
                    "grad_ref": wp.array3d(dtype=comp),
                    "grad_src": wp.array3d(dtype=comp),
                },
            )


@functools.cache
def geometry_kernel(pose_dtype: type) -> wp.Kernel:
    """The sweep's per-call preparation in one launch: (B*V, 4, 4) poses of `pose_dtype` ->
    float64 rotations (B*V) and translations (B*V) (the geometry's dtype), and the value checks'
    verdict, bad[0] = 1 where a pose holds a non-finite entry, bad[1] = 1 where a distance (flat,
    float64) is not finite and > 0 (`bad` zeroed first). Launch with dim = max(B*V, number of
    distances)."""

    @wp.kernel(module="unique", enable_backward=False)
    def prepare_geometry(
        pose: wp.array3d(dtype=pose_dtype),
        distances: wp.array(dtype=wp.float64),
        rot: wp.array(dtype=wp.mat33d),
        trans: wp.array(dtype=wp.vec3d),
        bad: wp.array(dtype=wp.int32),
    ):
        pose_unit = pose_dtype(1.0)  # (names pose_dtype in the body, so the annotations can see it)
        i = wp.tid()
        if i < pose.shape[0]:
            finite = pose_unit > pose_dtype(0.0)  # True, and dynamic (mutated in the loop)
            for r in range(4):
                for c in range(4):
                    if not wp.isfinite(pose[i, r, c]):
                        finite = False
            m = wp.mat33d()
            t = wp.vec3d()
            for r in range(3):
                t[r] = wp.float64(pose[i, r, 3])
                for c in range(3):
                    m[r, c] = wp.float64(pose[i, r, c])
            rot[i] = m
            trans[i] = t
            if not finite:
                bad[0] = 1
        if i < distances.shape[0]:
            d = distances[i]
            if not (wp.isfinite(d) and d > wp.float64(0.0)):
                bad[1] = 1

    return prepare_geometry
