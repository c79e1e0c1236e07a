"""Procedural tileable textures with natural-image statistics, and their mip chains.

Every texture is periodic (it tiles seamlessly) because it is built from periodic noise (1/f
spectra synthesised by FFT) and patterns with an integer number of periods per tile. Values
are linear-light RGB albedo in [0, 1].
"""

from __future__ import annotations

import numpy as np

TEXTURE_KINDS = (
    "noise",
    "plaster",
    "tiles",
    "bricks",
    "wood",
    "planks",
    "marble",
    "stone",
    "cobble",
    "granite",
    "fabric",
    "stripes",
    "carpet",
    "foliage",
    "asphalt",
    "painting",
)


def fractal_noise(rng: np.random.Generator, size: int, beta: float = 2.0, low: float = 1.0) -> np.ndarray:
    """(size, size) float64 periodic noise with power spectrum ~ 1/f^beta, zero mean, unit std.

    beta = 2 is the spectrum of natural photographs; larger is smoother. Frequencies below
    `low` cycles per tile are removed.
    """
    fx = np.fft.fftfreq(size) * size
    f = np.sqrt(fx[:, None] ** 2 + fx[None, :] ** 2)
    amp = np.where(f >= low, 1.0 / np.maximum(f, 1e-9) ** (beta / 2.0), 0.0)
    spec = (rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))) * amp
    out = np.fft.ifft2(spec).real
    out -= out.mean()
    return out / max(out.std(), 1e-12)


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    c = (np.arange(size) + 0.5) / size
    return np.meshgrid(c, c, indexing="xy")  # x varies along columns, y along rows


def _palette(
    rng: np.random.Generator,
    n: int,
    saturation: tuple[float, float] = (0.1, 0.6),
    value: tuple[float, float] = (0.25, 0.9),
    hue: float | None = None,
) -> np.ndarray:
    """(n, 3) related colours (HSV around one hue), linear RGB."""
    h0 = rng.uniform(0.0, 1.0) if hue is None else hue
    out = []
    for _ in range(n):
        h = (h0 + rng.normal(0.0, 0.04)) % 1.0
        s = rng.uniform(*saturation)
        v = rng.uniform(*value)
        out.append(_hsv_to_rgb(h, s, v))
    return srgb_to_linear(np.array(out))


def _hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    i = int(h * 6.0) % 6
    f = h * 6.0 - int(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1.0 / 2.4) - 0.055)


def _mix(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    w = np.clip(w, 0.0, 1.0)[..., None]
    return a * (1.0 - w) + b * w


def _sig(x: np.ndarray, k: float = 1.0) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-k * x))


def _detail(rng: np.random.Generator, size: int, amount: float) -> np.ndarray:
    """Multiplicative luminance grain with a natural spectrum, (size, size, 1)."""
    return (1.0 + amount * fractal_noise(rng, size, beta=1.6, low=2.0))[..., None]


def _worley(rng: np.random.Generator, size: int, cells: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Periodic Worley noise: (F1, F2 - F1, cell id) on a (size, size) grid, distances in tiles."""
    pts = rng.uniform(0.0, 1.0, (cells, 2))
    x, y = _grid(size)
    best = np.full((size, size), np.inf)
    second = np.full((size, size), np.inf)
    ident = np.zeros((size, size), np.int64)
    for k, (px, py) in enumerate(pts):
        dx = np.abs(x - px)
        dy = np.abs(y - py)
        d = np.hypot(np.minimum(dx, 1.0 - dx), np.minimum(dy, 1.0 - dy))  # torus distance
        closer = d < best
        second = np.where(closer, best, np.minimum(second, d))
        ident = np.where(closer, k, ident)
        best = np.where(closer, d, best)
    return best, second - best, ident


def make_texture(kind: str, rng: np.random.Generator, size: int = 256) -> tuple[np.ndarray, float]:
    """One procedural texture -> ((size, size, 3) float32 linear albedo, metres per tile).

    The physical scale is part of the texture's identity (a brick is ~0.25 m wide), and the
    renderer maps texture coordinates in metres through it.
    """
    if kind not in TEXTURE_KINDS:
        raise ValueError(f"kind: expected one of {TEXTURE_KINDS}, got {kind!r}")
    x, y = _grid(size)
    n = lambda beta=2.0, low=1.0: fractal_noise(rng, size, beta, low)  # noqa: E731
    if kind == "noise":
        c = _palette(rng, 2, saturation=(0.05, 0.7))
        img = _mix(c[0], c[1], 0.5 + 0.25 * n(2.0)) * _detail(rng, size, 0.1)
        scale = rng.uniform(0.5, 3.0)
    elif kind == "plaster":
        c = _palette(rng, 2, saturation=(0.0, 0.35), value=(0.55, 0.95))
        img = _mix(c[0], c[1], 0.5 + 0.2 * n(2.4)) * _detail(rng, size, 0.06)
        scale = rng.uniform(1.0, 3.0)
    elif kind in ("tiles", "bricks"):
        nx = int(rng.integers(2, 9)) if kind == "tiles" else int(rng.integers(2, 5))
        ny = nx if kind == "tiles" else 2 * nx * int(rng.integers(1, 3))
        gx = x * nx + np.where((np.floor(y * ny) % 2 == 1) & (kind == "bricks"), 0.5, 0.0)
        gy = y * ny
        cell = (np.floor(gx) % nx) * ny + np.floor(gy)
        fx, fy = gx - np.floor(gx), gy - np.floor(gy)
        mortar_w = rng.uniform(0.02, 0.08)
        edge = np.minimum(np.minimum(fx, 1 - fx) * (ny / nx if kind == "bricks" else 1.0), np.minimum(fy, 1 - fy))
        mortar = edge < mortar_w
        cols = _palette(rng, 4, saturation=(0.05, 0.6))
        jitter = np.random.default_rng(int(rng.integers(1 << 31))).uniform(0.0, 1.0, (nx * ny + 1,))
        base = _mix(cols[0], cols[1], jitter[cell.astype(np.int64)])
        base = base * _detail(rng, size, 0.12)
        grout = cols[2] * 0.5 + 0.5 * cols[3]
        img = np.where(mortar[..., None], grout * _detail(rng, size, 0.2), base)
        scale = (rng.uniform(0.15, 0.6) * nx) if kind == "tiles" else rng.uniform(0.2, 0.3) * nx
    elif kind in ("wood", "planks"):
        c = _palette(rng, 2, saturation=(0.35, 0.7), value=(0.25, 0.75), hue=rng.uniform(0.04, 0.11))
        k = int(rng.integers(6, 20))
        warp = 0.15 * n(3.0) + 0.02 * n(1.5, 8.0)
        rings = 0.5 + 0.5 * np.sin(2 * np.pi * (k * y + warp * 3.0 + 0.3 * np.sin(2 * np.pi * x)))
        grain = 0.5 + 0.3 * fractal_noise(rng, size, 1.2, 16.0)
        img = _mix(c[0], c[1], rings**2 * 0.8 + 0.2 * grain)
        if kind == "planks":
            np_ = int(rng.integers(3, 8))
            py = y * np_
            gap = np.minimum(py - np.floor(py), 1 - (py - np.floor(py))) < 0.03
            tone = np.random.default_rng(int(rng.integers(1 << 31))).uniform(0.75, 1.15, np_)
            img = img * tone[np.floor(py).astype(np.int64) % np_][..., None]
            img = np.where(gap[..., None], img * 0.35, img)
        img = img * _detail(rng, size, 0.05)
        scale = rng.uniform(0.6, 2.0)
    elif kind == "marble":
        c = _palette(rng, 3, saturation=(0.0, 0.3), value=(0.4, 0.95))
        v = np.sin(2 * np.pi * (int(rng.integers(1, 4)) * x + int(rng.integers(0, 3)) * y) + 4.0 * n(2.2))
        img = _mix(c[0], c[1], 0.5 + 0.5 * v)
        img = _mix(img, c[2], (np.abs(v) < 0.08) * 0.7)
        scale = rng.uniform(0.6, 2.5)
    elif kind in ("stone", "cobble"):
        cells = int(rng.integers(12, 40)) if kind == "cobble" else int(rng.integers(5, 15))
        f1, gap, ident = _worley(rng, size, cells)
        cols = _palette(rng, 3, saturation=(0.02, 0.35), value=(0.2, 0.8))
        shade = np.random.default_rng(int(rng.integers(1 << 31))).uniform(0.0, 1.0, cells)[ident]
        img = _mix(cols[0], cols[1], shade) * _detail(rng, size, 0.25)
        crack = gap < rng.uniform(0.008, 0.02)
        img = np.where(crack[..., None], cols[2] * 0.4, img)
        img = img * (1.0 - 0.8 * np.clip(f1 * 2.0, 0, 0.4))[..., None]
        scale = rng.uniform(1.0, 4.0)
    elif kind == "granite":
        c = _palette(rng, 3, saturation=(0.0, 0.25), value=(0.1, 0.9))
        a, b = n(1.0), n(1.4)
        img = _mix(c[0], c[1], 0.5 + 0.3 * n(2.5))
        img = _mix(img, c[2], (a > 1.2) * 1.0)
        img = _mix(img, c[0] * 0.3, (b > 1.5) * 1.0)
        scale = rng.uniform(0.3, 1.5)
    elif kind == "fabric":
        c = _palette(rng, 2, saturation=(0.2, 0.8))
        k = int(rng.integers(24, 64))
        weave = 0.5 + 0.25 * (np.sin(2 * np.pi * k * x) * np.sin(2 * np.pi * k * y))
        img = _mix(c[0], c[1], weave + 0.15 * n(2.0)) * _detail(rng, size, 0.08)
        scale = rng.uniform(0.3, 1.0)
    elif kind == "stripes":
        c = _palette(rng, 3, saturation=(0.1, 0.7))
        k = int(rng.integers(3, 12))
        s = (np.floor(x * k) % 3).astype(np.int64)
        img = c[s] * _detail(rng, size, 0.05)
        img = _mix(img, c[(s + 1) % 3], 0.1 + 0.1 * n(2.5))
        scale = rng.uniform(0.5, 2.0)
    elif kind == "carpet":
        c = _palette(rng, 2, saturation=(0.2, 0.7), value=(0.2, 0.7))
        img = _mix(c[0], c[1], 0.5 + 0.35 * n(1.3, 4.0)) * _detail(rng, size, 0.2)
        scale = rng.uniform(0.5, 1.5)
    elif kind == "foliage":
        c = _palette(rng, 3, saturation=(0.4, 0.8), value=(0.15, 0.6), hue=rng.uniform(0.18, 0.35))
        f1, gap, ident = _worley(rng, size, int(rng.integers(30, 80)))
        shade = np.random.default_rng(int(rng.integers(1 << 31))).uniform(0.0, 1.0, ident.max() + 1)[ident]
        img = _mix(c[0], c[1], shade) * _detail(rng, size, 0.3)
        img = _mix(img, c[2] * 0.3, np.clip(gap < 0.01, 0, 1) * 0.8)
        scale = rng.uniform(1.0, 3.0)
    elif kind == "asphalt":
        c = _palette(rng, 2, saturation=(0.0, 0.08), value=(0.12, 0.4))
        img = _mix(c[0], c[1], 0.5 + 0.3 * n(1.1, 2.0)) * _detail(rng, size, 0.25)
        scale = rng.uniform(1.0, 4.0)
    else:  # painting: a smooth colourful picture with a few blobs, hung in frames
        c = _palette(rng, 4, saturation=(0.3, 0.9), value=(0.2, 0.95), hue=None)
        w1, w2, w3 = _sig(n(3.0), 3.0), _sig(n(3.5), 3.0), _sig(n(2.5), 4.0)
        img = _mix(_mix(c[0], c[1], w1), _mix(c[2], c[3], w2), w3) * _detail(rng, size, 0.05)
        scale = 1.0
    img = np.clip(np.asarray(img, np.float64), 0.0, 1.0).astype(np.float32)
    return img, float(scale)


def mip_chain(img: np.ndarray) -> np.ndarray:
    """(T, T, 3) with T a power of two -> (T*T*4/3 rounded, 3) float32: levels T, T/2, ..., 1 flattened."""
    t = img.shape[0]
    if img.ndim != 3 or img.shape[1] != t or img.shape[2] != 3 or t & (t - 1):
        raise ValueError(f"img: expected (T, T, 3) with T a power of two, got {img.shape}")
    levels = [img.reshape(-1, 3)]
    cur = img.astype(np.float64)
    while cur.shape[0] > 1:
        cur = 0.25 * (cur[0::2, 0::2] + cur[1::2, 0::2] + cur[0::2, 1::2] + cur[1::2, 1::2])
        levels.append(cur.reshape(-1, 3))
    return np.concatenate(levels, 0).astype(np.float32)
