"""Torch side of the ray caster (`fova_warp.kernels.render`): worlds, rays and camera views.

`WarpWorld(scene)` uploads a `Scene` (BVH build included) once; `render_rays` casts arbitrary
rays; `render_view` renders one camera of `fova_warp.cameras` at a pose, optionally
supersampled, and tone-maps the result into an sRGB image in [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from fova_warp._warp import to_wp, torch_stream
from fova_warp.data.scenes import Scene
from fova_warp.data.textures import mip_chain
from fova_warp.kernels import render as K

MAX_DISTANCE = 1.0e4  # metres; anything further is sky


@dataclass
class RayHits:
    """Per-ray results, all with the rays' leading shape (...).

    color (..., 3) float32 linear radiance (not tone-mapped); distance (...) float32 metres along
    the unit ray, NaN where nothing was hit; normal (..., 3) float32 world-space unit normal facing
    the ray (0 on a miss); valid (...) bool hit mask; material (...) int32 (-1 on a miss).
    """

    color: torch.Tensor
    distance: torch.Tensor
    normal: torch.Tensor
    valid: torch.Tensor
    material: torch.Tensor


class WarpWorld:
    """A `Scene` on a Warp device: BVH, textures (mip-mapped), materials and lights."""

    def __init__(self, scene: Scene, device: str = "cpu") -> None:
        """scene: the world; device: a Warp device ("cpu", "cuda:0") to build and render on."""
        if not isinstance(scene, Scene):
            raise TypeError(f"scene: expected a fova_warp.data.scenes.Scene, got {type(scene).__name__}")
        if scene.num_triangles == 0:
            raise ValueError("scene: expected at least one triangle")
        self.scene = scene
        self.device = str(wp.get_device(device))
        self.torch_device = wp.device_to_torch(self.device)
        sizes = {m.texture.shape[0] for m in scene.materials}
        tex_size = max(sizes)
        chains = [mip_chain(_upsample_to(m.texture, tex_size)) for m in scene.materials]
        f = scene.num_triangles
        idx = np.arange(3 * f, dtype=np.int32)
        # keep references: Warp arrays built from numpy must outlive the mesh
        self._points = wp.array(scene.vertices, dtype=wp.vec3, device=device)
        self._indices = wp.array(idx, dtype=wp.int32, device=device)
        self.mesh = wp.Mesh(points=self._points, indices=self._indices)
        w = K.World()
        w.mesh = self.mesh.id
        w.face_material = wp.array(scene.face_material, dtype=wp.int32, device=device)
        w.corner_uv = wp.array(scene.corner_uv, dtype=wp.vec2, device=device)
        w.corner_normal = wp.array(scene.corner_normal, dtype=wp.vec3, device=device)
        spheres = scene.spheres if len(scene.spheres) else np.zeros((1, 4), np.float32)
        w.spheres = wp.array(spheres, dtype=wp.vec4, device=device)
        smat = scene.sphere_material if len(scene.spheres) else np.zeros(1, np.int32)
        w.sphere_material = wp.array(smat, dtype=wp.int32, device=device)
        w.num_spheres = len(scene.spheres)
        w.mat_scale = wp.array(np.array([m.scale for m in scene.materials], np.float32), device=device)
        w.mat_emission = wp.array(np.array([m.emission for m in scene.materials], np.float32), device=device)
        w.textures = wp.array(np.stack(chains), dtype=wp.vec3, device=device)
        w.tex_size = tex_size
        w.num_levels = int(math.log2(tex_size)) + 1
        kinds = [K.LIGHT_POINT if li.kind == "point" else K.LIGHT_DIRECTIONAL for li in scene.lights] or [0]
        vecs = [_unit(li.vector) if li.kind == "directional" else li.vector for li in scene.lights] or [(0, 0, 0)]
        cols = [li.color for li in scene.lights] or [(0, 0, 0)]
        w.light_kind = wp.array(np.array(kinds, np.int32), dtype=wp.int32, device=device)
        w.light_vec = wp.array(np.array(vecs, np.float32), dtype=wp.vec3, device=device)
        w.light_color = wp.array(np.array(cols, np.float32), dtype=wp.vec3, device=device)
        w.num_lights = len(scene.lights)
        w.ambient_up = wp.vec3(*scene.ambient_up)
        w.ambient_down = wp.vec3(*scene.ambient_down)
        w.sky_zenith = wp.vec3(*scene.sky_zenith)
        w.sky_horizon = wp.vec3(*scene.sky_horizon)
        w.max_distance = MAX_DISTANCE
        self.world = w


def _unit(v) -> tuple[float, float, float]:
    a = np.asarray(v, np.float64)
    a = a / np.linalg.norm(a)
    return (float(a[0]), float(a[1]), float(a[2]))


def _upsample_to(tex: np.ndarray, size: int) -> np.ndarray:
    rep = size // tex.shape[0]
    if rep * tex.shape[0] != size:
        raise ValueError(f"texture sizes must be powers of two, got {tex.shape[0]} and {size}")
    return np.repeat(np.repeat(tex, rep, 0), rep, 1) if rep > 1 else tex


def render_rays(
    world: WarpWorld, origins: torch.Tensor, dirs: torch.Tensor, spread: torch.Tensor | None = None, shade: bool = True
) -> RayHits:
    """Cast rays into `world`.

    origins, dirs: (..., 3) float (or origins (3,), shared); dirs unit length, or zero for rays
    to skip. spread: (...) angular size of each ray's pixel in radians (for texture filtering;
    None: the sharpest mip level). shade=False skips texturing and lighting (color is 0) for
    geometry-only queries. The rays move to the world's device; RayHits come back there.
    """
    if not isinstance(world, WarpWorld):
        raise TypeError(f"world: expected WarpWorld, got {type(world).__name__}")
    for name, t in (("origins", origins), ("dirs", dirs)):
        if not isinstance(t, torch.Tensor) or t.ndim < 1 or t.shape[-1] != 3:
            raise ValueError(f"{name}: expected a (..., 3) tensor, got {getattr(t, 'shape', type(t).__name__)}")
    shape = dirs.shape[:-1]
    dev = world.torch_device
    d = dirs.detach().to(device=dev, dtype=torch.float32).reshape(-1, 3).contiguous()
    o = torch.broadcast_to(origins.detach().to(device=dev, dtype=torch.float32), dirs.shape)
    o = o.reshape(-1, 3).contiguous()
    n = d.shape[0]
    if spread is None:
        sp = torch.zeros(1, dtype=torch.float32, device=dev)
        use_spread = 0
    else:
        sp = torch.broadcast_to(spread.detach().to(device=dev, dtype=torch.float32), shape).reshape(-1).contiguous()
        use_spread = 1
    color = torch.empty((n, 3), dtype=torch.float32, device=dev)
    distance = torch.empty(n, dtype=torch.float32, device=dev)
    normal = torch.empty((n, 3), dtype=torch.float32, device=dev)
    material = torch.empty(n, dtype=torch.int32, device=dev)
    if n:
        with torch_stream(d):
            wp.launch(
                K.render_kernel,
                dim=n,
                inputs=[world.world, to_wp(o, wp.vec3), to_wp(d, wp.vec3), to_wp(sp), use_spread, int(shade)],
                outputs=[to_wp(color, wp.vec3), to_wp(distance), to_wp(normal, wp.vec3), to_wp(material)],
                device=world.device,
            )
    return RayHits(
        color=color.reshape(*shape, 3),
        distance=distance.reshape(shape),
        normal=normal.reshape(*shape, 3),
        valid=(material >= 0).reshape(shape),
        material=material.reshape(shape),
    )


def pixel_spread(dirs: torch.Tensor) -> torch.Tensor:
    """(..., H, W, 3) unit ray directions of an image grid -> (..., H, W) angular pixel size (radians).

    The larger of the horizontal and vertical neighbour distances (chords, equal to the angle
    to first order), for texture filtering; rays next to invalid (zero) rays fall back to the
    other axis, and isolated rays get 0.
    """
    if dirs.ndim < 3 or dirs.shape[-1] != 3:
        raise ValueError(f"dirs: expected (..., H, W, 3), got {tuple(dirs.shape)}")
    d = dirs.to(torch.float32)
    ok = (d * d).sum(-1) > 0.25

    def axis(dim: int) -> torch.Tensor:  # dim: the image axis in `d` (-3 rows, -2 columns)
        n = ok.shape[dim + 1]
        diff = (d.diff(dim=dim) ** 2).sum(-1).sqrt()
        both = ok.narrow(dim + 1, 1, n - 1) & ok.narrow(dim + 1, 0, n - 1)
        diff = torch.where(both, diff, torch.zeros_like(diff))
        return torch.cat([diff, diff.narrow(dim + 1, n - 2, 1)], dim=dim + 1)  # last pixel: previous gap

    return torch.maximum(axis(-3), axis(-2))


@dataclass
class View:
    """One rendered camera view.

    image (3, H, W) float32 sRGB in [0, 1] (0 outside the camera's field of view); distance
    (1, H, W) float32 metres along the ray, NaN where unknown (sky, outside the field of view);
    normal (3, H, W) float32 world-space; valid (H, W) bool (a surface was hit). A Cube camera
    gives (6, 3, W, W), (6, 1, W, W), (6, 3, W, W) and (6, W, W).
    """

    image: torch.Tensor
    distance: torch.Tensor
    normal: torch.Tensor
    valid: torch.Tensor


def camera_rays(camera, cam_to_world: torch.Tensor, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """World rays of every pixel of `camera`: (origin (3,), dirs (*grid, 3), valid (*grid)) float32.

    cam_to_world: (4, 4). Rays the camera marks invalid come back as zero directions. device:
    where to compute (default: cam_to_world's).
    """
    if not isinstance(cam_to_world, torch.Tensor) or cam_to_world.shape != (4, 4):
        raise ValueError(f"cam_to_world: expected a (4, 4) tensor, got {getattr(cam_to_world, 'shape', cam_to_world)}")
    device = cam_to_world.device if device is None else device
    T = cam_to_world.to(device=device, dtype=torch.float64)
    grid = camera.pixel_grid(dtype=torch.float64, device=device)
    d_cam, ok = camera.unproject(grid)
    d = d_cam @ T[:3, :3].T
    d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    d = torch.where(ok[..., None], d, torch.zeros_like(d))
    return T[:3, 3].to(torch.float32), d.to(torch.float32), ok


def tone_map(radiance: torch.Tensor, exposure: float) -> torch.Tensor:
    """Linear radiance (..., 3) -> sRGB in [0, 1]: exposure, a soft shoulder, then the sRGB curve."""
    x = radiance.clamp_min(0.0) * exposure
    x = x / (1.0 + 0.25 * x)  # Reinhard-style shoulder keeps lamps and windows from clipping hard
    x = x.clamp(0.0, 1.0)
    return torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.pow(1.0 / 2.4) - 0.055)


def render_view(
    world: WarpWorld, camera, cam_to_world: torch.Tensor, supersample: int = 1, exposure: float | None = None
) -> View:
    """Render `camera` (any fova_warp.cameras image camera, or Cube) placed at `cam_to_world` (4, 4).

    supersample s > 1 averages the colour of s x s sub-pixel rays (the camera `resized` by s);
    distance, normal and validity always come from the pixel-centre ray, so the distance is the
    exact ray distance of the pixel centre. exposure defaults to the scene's. The View's
    tensors are on the world's device.
    """
    if not isinstance(supersample, int) or supersample < 1:
        raise ValueError(f"supersample: expected an int >= 1, got {supersample!r}")
    exposure = world.scene.exposure if exposure is None else float(exposure)
    origin, dirs, ok = camera_rays(camera, cam_to_world, world.torch_device)
    spread = pixel_spread(dirs) if min(camera.width, camera.height) > 1 else None
    geo = render_rays(world, origin, dirs, spread=spread, shade=supersample == 1)
    if supersample == 1:
        color = geo.color
    else:
        s = supersample
        fine = camera.resized(camera.width * s, camera.height * s)
        _, fdirs, fok = camera_rays(fine, cam_to_world, world.torch_device)
        fspread = None if spread is None else spread.repeat_interleave(s, -2).repeat_interleave(s, -1) / s
        hits = render_rays(world, origin, fdirs, spread=fspread)
        c = torch.where(fok[..., None], hits.color, torch.zeros_like(hits.color))
        w = fok.to(torch.float32)[..., None]
        *lead, hh, ww, _ = c.shape
        c = c.reshape(*lead, hh // s, s, ww // s, s, 3).sum((-4, -2))
        w = w.reshape(*lead, hh // s, s, ww // s, s, 1).sum((-4, -2))
        color = c / w.clamp_min(1.0)
    image = tone_map(color, exposure)
    image = torch.where(ok[..., None], image, torch.zeros_like(image))
    return View(
        image=image.movedim(-1, -3).contiguous(),
        distance=geo.distance.unsqueeze(-3).contiguous(),
        normal=geo.normal.movedim(-1, -3).contiguous(),
        valid=geo.valid & ok,
    )


__all__ = ["WarpWorld", "RayHits", "View", "render_rays", "render_view", "camera_rays", "pixel_spread", "tone_map"]
