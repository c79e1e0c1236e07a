"""Ray-cast rendering of textured synthetic worlds: one thread per ray, forward only.

A world is a triangle `wp.Mesh` plus a few analytic spheres (exact distances and smooth
normals), materials that each own one tileable RGB texture stored as a full mip chain, and up
to a handful of lights (directional or point, with hard shadows) over a hemispherical ambient
term. Shading is Lambertian, hence view independent, so that two views of one surface point
agree in colour (the photometric consistency a stereo method relies on).
"""

from __future__ import annotations

import warp as wp

# Data generation never needs gradients: no adjoint code is generated (a faster compile).
wp.set_module_options({"enable_backward": False})

LIGHT_DIRECTIONAL = wp.constant(0)
LIGHT_POINT = wp.constant(1)
NO_HIT = wp.constant(-1)
# Shadow rays start this far (relative to the hit distance, plus an absolute floor) off the surface.
SHADOW_EPS_REL = wp.constant(1.0e-4)
SHADOW_EPS_ABS = wp.constant(1.0e-4)


@wp.struct
class World:
    """Everything a ray needs; built by fova_warp.data.render.WarpWorld."""

    mesh: wp.uint64
    # per face: material index; per face corner (3 per face): texture coordinate in metres, shading normal
    face_material: wp.array(dtype=wp.int32)
    corner_uv: wp.array(dtype=wp.vec2)
    corner_normal: wp.array(dtype=wp.vec3)
    # analytic spheres: (centre, radius), material
    spheres: wp.array(dtype=wp.vec4)
    sphere_material: wp.array(dtype=wp.int32)
    num_spheres: int
    # materials: metres per texture repeat, emitted radiance scale (0: none)
    mat_scale: wp.array(dtype=wp.float32)
    mat_emission: wp.array(dtype=wp.float32)
    # textures: one mip chain per material, level l (size tex_size >> l) starting at texel offset
    # tex_size^2 * (1 - 4^-l) * 4 / 3
    textures: wp.array2d(dtype=wp.vec3)
    tex_size: int
    num_levels: int
    # lights: kind, direction towards the light (directional) or position (point), radiance
    light_kind: wp.array(dtype=wp.int32)
    light_vec: wp.array(dtype=wp.vec3)
    light_color: wp.array(dtype=wp.vec3)
    num_lights: int
    # hemispherical ambient: radiance from "up" (-y, world frame is y down) and from below
    ambient_up: wp.vec3
    ambient_down: wp.vec3
    # background radiance for rays that hit nothing: zenith and horizon colours
    sky_zenith: wp.vec3
    sky_horizon: wp.vec3
    max_distance: float


@wp.func
def ray_sphere(o: wp.vec3, d: wp.vec3, sphere: wp.vec4, t_max: float):
    """Nearest t in (0, t_max) where the unit ray o + t d meets the sphere; -1 if none.

    Solved in float64 with the cancellation-free quadratic so that distances stay exact to
    float32 rounding even for a camera close to a large sphere.
    """
    ox = wp.float64(o[0]) - wp.float64(sphere[0])
    oy = wp.float64(o[1]) - wp.float64(sphere[1])
    oz = wp.float64(o[2]) - wp.float64(sphere[2])
    dx = wp.float64(d[0])
    dy = wp.float64(d[1])
    dz = wp.float64(d[2])
    r = wp.float64(sphere[3])
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - r * r
    disc = b * b - a * c
    result = float(-1.0)  # noqa: UP018 (typed: Warp mutates it below)
    if disc >= wp.float64(0.0):
        sq = wp.sqrt(disc)
        q = -b - sq
        if b < wp.float64(0.0):
            q = -b + sq
        t0 = wp.float64(-1.0)
        t1 = wp.float64(-1.0)
        if q != wp.float64(0.0):
            t0 = q / a
            t1 = c / q
        lo = wp.min(t0, t1)
        hi = wp.max(t0, t1)
        t = lo
        if t <= wp.float64(0.0):
            t = hi
        if t > wp.float64(0.0) and t < wp.float64(t_max):
            result = float(t)
    return result


@wp.func
def mip_offset(level: int, size: int):
    off = int(0)  # noqa: UP018 (typed: Warp mutates it below)
    s = size
    for _l in range(level):
        off += s * s
        s = s / 2
    return off


@wp.func
def texel(world: World, m: int, level: int, x: int, y: int):
    s = wp.max(world.tex_size >> level, 1)
    xx = ((x % s) + s) % s  # textures tile: coordinates wrap
    yy = ((y % s) + s) % s
    return world.textures[m, mip_offset(level, world.tex_size) + yy * s + xx]


@wp.func
def bilinear(world: World, m: int, level: int, uv: wp.vec2):
    s = wp.max(world.tex_size >> level, 1)
    fx = uv[0] * float(s) - 0.5
    fy = uv[1] * float(s) - 0.5
    x0f = wp.floor(fx)
    y0f = wp.floor(fy)
    ax = fx - x0f
    ay = fy - y0f
    x0 = int(x0f)
    y0 = int(y0f)
    c00 = texel(world, m, level, x0, y0)
    c10 = texel(world, m, level, x0 + 1, y0)
    c01 = texel(world, m, level, x0, y0 + 1)
    c11 = texel(world, m, level, x0 + 1, y0 + 1)
    return (c00 * (1.0 - ax) + c10 * ax) * (1.0 - ay) + (c01 * (1.0 - ax) + c11 * ax) * ay


@wp.func
def sample_texture(world: World, m: int, uv_metres: wp.vec2, footprint: float):
    """Trilinear (mip-mapped) lookup; `footprint` is the pixel's size on the surface in metres."""
    scale = world.mat_scale[m]
    uv = uv_metres / scale
    texel_size = scale / float(world.tex_size)
    lod = float(0.0)  # noqa: UP018 (typed: Warp mutates it below)
    if footprint > texel_size:
        lod = wp.log2(footprint / texel_size)
    lod = wp.min(lod, float(world.num_levels - 1))
    l0 = int(wp.floor(lod))
    l1 = wp.min(l0 + 1, world.num_levels - 1)
    a = lod - float(l0)
    c = bilinear(world, m, l0, uv)
    if a > 0.0:
        c = c * (1.0 - a) + bilinear(world, m, l1, uv) * a
    return c


@wp.func
def occluded(world: World, p: wp.vec3, d: wp.vec3, t_max: float):
    """Whether anything blocks the unit ray p + t d for t in (0, t_max)."""
    hit = wp.mesh_query_ray_anyhit(world.mesh, p, d, t_max)
    if not hit:
        for s in range(world.num_spheres):
            if ray_sphere(p, d, world.spheres[s], t_max) > 0.0:
                hit = True
    return hit


@wp.func
def sky(world: World, d: wp.vec3):
    up = wp.clamp(-d[1], 0.0, 1.0)  # world frame: y points down
    w = wp.sqrt(up)
    return world.sky_horizon * (1.0 - w) + world.sky_zenith * w


@wp.kernel
def render_kernel(
    world: World,
    origins: wp.array(dtype=wp.vec3),
    dirs: wp.array(dtype=wp.vec3),
    spread: wp.array(dtype=wp.float32),
    use_spread: int,
    shade: int,
    # outputs
    color: wp.array(dtype=wp.vec3),
    distance: wp.array(dtype=wp.float32),
    normal: wp.array(dtype=wp.vec3),
    material: wp.array(dtype=wp.int32),
):
    """One thread per ray: nearest hit (mesh or sphere), then texture and lighting.

    `dirs` must be unit vectors (distances are measured along them); zero-length directions
    (rays a camera marks invalid) return no hit. Misses get the sky radiance, distance NaN,
    normal 0 and material NO_HIT.
    """
    i = wp.tid()
    o = origins[i]
    d = dirs[i]
    nan = wp.nan
    color[i] = wp.vec3(0.0)
    distance[i] = nan
    normal[i] = wp.vec3(0.0)
    material[i] = NO_HIT
    if wp.length_sq(d) < 0.5:
        return

    t_best = world.max_distance
    m = int(NO_HIT)
    n = wp.vec3(0.0)
    uv = wp.vec2(0.0)

    q = wp.mesh_query_ray(world.mesh, o, d, t_best)
    if q.result:
        t_best = q.t
        f = q.face
        m = world.face_material[f]
        w2 = 1.0 - q.u - q.v  # Warp's barycentrics weight the face's first and second vertex
        uv = world.corner_uv[3 * f] * q.u + world.corner_uv[3 * f + 1] * q.v + world.corner_uv[3 * f + 2] * w2
        n = (
            world.corner_normal[3 * f] * q.u
            + world.corner_normal[3 * f + 1] * q.v
            + world.corner_normal[3 * f + 2] * w2
        )
        if wp.length_sq(n) < 1.0e-12:
            n = q.normal
    sphere_hit = int(-1)  # noqa: UP018 (typed: Warp mutates it below)
    for s in range(world.num_spheres):
        ts = ray_sphere(o, d, world.spheres[s], t_best)
        if ts > 0.0:
            t_best = ts
            sphere_hit = s
    if sphere_hit >= 0:
        sph = world.spheres[sphere_hit]
        m = world.sphere_material[sphere_hit]
        c = wp.vec3(sph[0], sph[1], sph[2])
        n = (o + d * t_best - c) / sph[3]
        # texture coordinates from longitude/latitude on the sphere, in metres along the surface
        lon = wp.atan2(n[0], n[2])
        lat = wp.asin(wp.clamp(-n[1], -1.0, 1.0))
        uv = wp.vec2(lon * sph[3], lat * sph[3])

    if m == NO_HIT:
        if shade != 0:
            color[i] = sky(world, d)
        return

    n = wp.normalize(n)
    if wp.dot(n, d) > 0.0:  # two-sided surfaces: light the side the ray sees
        n = -n
    distance[i] = t_best
    normal[i] = n
    material[i] = m
    if shade == 0:
        return

    p = o + d * t_best
    cos_view = wp.max(wp.abs(wp.dot(n, d)), 0.2)
    footprint = float(0.0)  # noqa: UP018 (typed: Warp mutates it below)
    if use_spread != 0:
        footprint = t_best * spread[i] / cos_view
    albedo = sample_texture(world, m, uv, footprint)

    up = wp.clamp(-n[1], -1.0, 1.0) * 0.5 + 0.5
    radiance = wp.cw_mul(albedo, world.ambient_up * up + world.ambient_down * (1.0 - up))
    eps = SHADOW_EPS_ABS + SHADOW_EPS_REL * t_best
    ps = p + n * eps
    for k in range(world.num_lights):
        lc = world.light_color[k]
        ldir = world.light_vec[k]
        ldist = world.max_distance
        atten = float(1.0)  # noqa: UP018 (typed: Warp mutates it below)
        if world.light_kind[k] == LIGHT_POINT:
            to_light = world.light_vec[k] - ps
            ldist = wp.length(to_light)
            ldir = to_light / wp.max(ldist, 1.0e-6)
            atten = 1.0 / (1.0 + ldist * ldist)
            ldist = ldist - eps
        ndotl = wp.dot(n, ldir)
        if ndotl > 0.0:
            if not occluded(world, ps, ldir, ldist):
                radiance += wp.cw_mul(albedo, lc) * (ndotl * atten)
    radiance += albedo * world.mat_emission[m]
    color[i] = radiance
