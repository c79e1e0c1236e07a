"""Padding rules of the canonical representations: ERP (circular in longitude) and cube (neighbours).

A padding rule is passed to every padding-aware layer at call time (`layer(x, pad)`), so each
network is written once and runs on either representation: `ErpPadding` wraps longitude and
zero-pads latitude; `CubeFaces` is a sparse batch of cube faces (culled faces skipped) that pads
each face with texels gathered from its neighbours through the extended face plane (paper Eq. 5).
`None` means plain zero padding. Torch only (no Warp).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol

import torch
import torch.nn.functional as F
from torch import nn

from fova_warp.cube_faces import FACE_AXES  # rows: image x, image y, optical axis of each face

# The authors' release (nvTorchCam's OpenGL cube-map table) has the same faces in the same order,
# each stored upside down relative to ours: its rows run along our -image y.
RELEASE_FACE_AXES = tuple((x, tuple(-c for c in y), z) for x, y, z in FACE_AXES)


class Padding(Protocol):
    """What a padding-aware layer asks of a padding rule."""

    def pad(self, x: torch.Tensor, p: int) -> tuple[torch.Tensor, tuple[int, int]]:
        """Pad the last two (spatial) axes of `x` by `p` where the rule knows the neighbours.

        Returns the padded tensor and the padding (rows, columns) still to be applied by the
        consuming op itself (zeros for a conv, -inf for a max-pool, clamping for upsampling).
        """
        ...


def pad_or_default(rule: Padding | None, x: torch.Tensor, p: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """`rule.pad(x, p)`, or leave all padding to the op when `rule` is None."""
    if rule is None or p == 0:
        return x, (p, p)
    return rule.pad(x, p)


class ErpPadding:
    """ERP rule: circular in longitude (the left and right borders are one meridian); latitude is
    left to the op (zeros for convs, as the paper's CircConv)."""

    def pad(self, x: torch.Tensor, p: int) -> tuple[torch.Tensor, tuple[int, int]]:
        if p > x.shape[-1]:
            raise ValueError(f"ERP padding {p} exceeds the width {x.shape[-1]}")
        # One concatenation (one kernel) for any rank; F.pad's circular mode copies three times.
        return torch.cat([x[..., -p:], x, x[..., :p]], dim=-1), (p, 0)


# ---------------------------------------------------------------------------------------- cube


def border_coordinates(w: int, p: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(rows, columns) of the padding ring of a (w+2p)^2 padded face, in texel units of the face.

    Order: top strip (p rows of w+2p), bottom strip, left strip (w rows of p), right strip, each
    row-major.
    """
    full = torch.arange(-p, w + p)
    inner = torch.arange(w)
    top = torch.arange(-p, 0)
    bottom = torch.arange(w, w + p)
    left, right = top, bottom
    parts = [
        torch.cartesian_prod(top, full),
        torch.cartesian_prod(bottom, full),
        torch.cartesian_prod(inner, left),
        torch.cartesian_prod(inner, right),
    ]
    yx = torch.cat(parts, dim=0)
    return yx[:, 0], yx[:, 1]


def cube_pad_index(w: int, p: int, face_axes: tuple = FACE_AXES) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest-neighbour source of every padding texel of every face.

    Returns `src_face (6, K) int64` and `src_texel (6, K) int64` (row * w + column of the source
    face) for the K = (w+2p)^2 - w^2 ring texels in `border_coordinates` order. The centre of a
    ring texel on the extended face plane is a ray; it belongs to the face whose axis is closest
    (ties to the lowest face, as everywhere in the package), and the texel of that face containing
    the ray is the source. Computed in float64. `face_axes`: each face's (image x, image y,
    axis) rows, `FACE_AXES` (ours) or `RELEASE_FACE_AXES` (the release's orientation).
    """
    if w < 1 or p < 1:
        raise ValueError(f"cube padding needs w >= 1 and p >= 1, got w={w}, p={p}")
    axes = torch.tensor(face_axes, dtype=torch.float64)  # (6, 3, 3)
    rows, cols = border_coordinates(w, p)
    a = (2.0 * cols.double() + 1.0) / w - 1.0
    b = (2.0 * rows.double() + 1.0) / w - 1.0
    rays = a[None, :, None] * axes[:, None, 0] + b[None, :, None] * axes[:, None, 1] + axes[:, None, 2]
    # Every axis component of a ray is exactly one of +-a, +-b, +-1, so ties are exact.
    src_face = torch.einsum("fkc,gc->fkg", rays, axes[:, 2]).argmax(dim=-1)  # first max wins
    src_axes = axes[src_face]  # (6, K, 3, 3)
    depth = (rays * src_axes[..., 2, :]).sum(-1)
    a2 = (rays * src_axes[..., 0, :]).sum(-1) / depth
    b2 = (rays * src_axes[..., 1, :]).sum(-1) / depth
    col2 = torch.floor((a2 + 1.0) * 0.5 * w).long().clamp(0, w - 1)
    row2 = torch.floor((b2 + 1.0) * 0.5 * w).long().clamp(0, w - 1)
    return src_face, row2 * w + col2


class CubePadMaps(nn.Module):
    """Cube-padding index maps, one pair of buffers per (face width, padding), built once.

    The `(w, p)` pairs given are built at construction (so `.to(device)` moves them); others are
    built on first use, on the device asked for. Buffers are not persistent: they are a pure
    function of (w, p) and stay out of checkpoints.
    """

    def __init__(self, pairs: Iterable[tuple[int, int]] = (), face_axes: tuple = FACE_AXES) -> None:
        super().__init__()
        self.face_axes = face_axes
        for w, p in pairs:
            self._build(w, p, torch.device("cpu"))

    def _build(self, w: int, p: int, device: torch.device) -> None:
        src_face, src_texel = cube_pad_index(w, p, self.face_axes)
        self.register_buffer(f"face_w{w}_p{p}", src_face.to(device), persistent=False)
        self.register_buffer(f"texel_w{w}_p{p}", src_texel.to(device), persistent=False)

    def get(self, w: int, p: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """`(src_face (6, K), src_texel (6, K))` for face width w and padding p, on `device`."""
        name = f"face_w{w}_p{p}"
        if not hasattr(self, name):
            self._build(w, p, device)
        src_face, src_texel = getattr(self, name), getattr(self, f"texel_w{w}_p{p}")
        if src_face.device != device:
            src_face, src_texel = src_face.to(device), src_texel.to(device)
        return src_face, src_texel


class CubeFaces:
    """A sparse batch of cube faces and the padding rule between them.

    `present (M, 6) bool` says which faces of M cubes are computed; tensors inside the networks
    are `(N, ..., w, w)` with N = present.sum(), rows in row-major order of `present`. Padding
    gathers from neighbouring faces of the same cube; a culled neighbour pads with zeros. With
    `cube_padding=False` every face is zero-padded on its own (the paper's ablation).
    """

    def __init__(self, present: torch.Tensor, maps: CubePadMaps, cube_padding: bool = True) -> None:
        if present.dim() != 2 or present.shape[1] != 6 or present.dtype != torch.bool:
            raise ValueError(f"present must be (M, 6) bool, got {tuple(present.shape)} {present.dtype}")
        self.present = present
        self.num_cubes = present.shape[0]
        self.index = present.reshape(-1).nonzero().squeeze(1)  # (N,) flat face index m*6+f
        slot = torch.full((present.numel(),), -1, dtype=torch.long, device=present.device)
        slot[self.index] = torch.arange(self.index.numel(), device=present.device)
        self.slot = slot  # (M*6,) row of each face in the sparse batch, -1 where culled
        self.maps = maps
        self.cube_padding = cube_padding
        self._gather: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    @property
    def num_faces(self) -> int:
        return int(self.index.numel())

    def gather(self, dense: torch.Tensor) -> torch.Tensor:
        """`(M, 6, ...)` -> `(N, ...)`: the present faces."""
        if dense.shape[:2] != (self.num_cubes, 6):
            raise ValueError(f"expected a (M={self.num_cubes}, 6, ...) tensor, got {tuple(dense.shape)}")
        return dense.reshape(self.num_cubes * 6, *dense.shape[2:])[self.index]

    def scatter(self, sparse: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
        """`(N, ...)` -> `(M, 6, ...)`, culled faces filled with `fill`."""
        out = sparse.new_full((self.num_cubes * 6, *sparse.shape[1:]), fill)
        out.index_copy_(0, self.index, sparse)
        return out.reshape(self.num_cubes, 6, *sparse.shape[1:])

    def _sources(self, w: int, p: int, device: torch.device) -> tuple[torch.Tensor, ...]:
        """(source rows (N, K), source texels (N, K), neighbour present (N, K), ring positions (K,))."""
        key = (w, p)
        if key not in self._gather:
            src_face, src_texel = self.maps.get(w, p, device)
            face = self.index % 6
            cube = self.index // 6
            rows = self.slot[cube[:, None] * 6 + src_face[face]]  # (N, K)
            r, c = border_coordinates(w, p)
            ring = ((r + p) * (w + 2 * p) + (c + p)).to(device)
            self._gather[key] = (rows.clamp(min=0), src_texel[face], rows >= 0, ring)
        return self._gather[key]

    def pad(self, x: torch.Tensor, p: int) -> tuple[torch.Tensor, tuple[int, int]]:
        """`(N, ..., w, w)` -> `(N, ..., w+2p, w+2p)`; nothing is left to the op."""
        if not self.cube_padding:
            return x, (p, p)
        n, w = x.shape[0], x.shape[-1]
        if x.shape[-2] != w or n != self.num_faces:
            raise ValueError(f"expected ({self.num_faces}, ..., w, w) faces, got {tuple(x.shape)}")
        mid = x.shape[1:-2]
        flat = x.reshape(n, -1, w * w)
        rows, texels, ok, ring_at = self._sources(w, p, x.device)
        ring = flat[rows, :, texels]  # (N, K, C'): the neighbours' texels
        ring = (ring * ok[..., None].to(ring.dtype)).transpose(1, 2)  # culled neighbours -> 0
        # One copy of the face into a zero ring, then the K ring texels written in place.
        out = F.pad(flat.reshape(n, -1, w, w), (p, p, p, p)).reshape(n, flat.shape[1], -1)
        out.index_copy_(2, ring_at, ring)
        return out.reshape(n, *mid, w + 2 * p, w + 2 * p), (0, 0)
