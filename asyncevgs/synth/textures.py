"""Textures for the synthetic scenes: images shipped with scikit-image plus procedural ones.

Every texture is a square [S, S, 3] float32 in *linear* RGB (sRGB-decoded), S a power of two.
Procedural textures are seeded, so a scene is a pure function of its preset and seed. Only
scikit-image images that load offline from the installed wheel are used (astronaut, chelsea, coffee,
rocket, hubble_deep_field, immunohistochemistry, colorwheel, brick, grass, gravel, text, page).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from asyncevgs.errors import InputError
from asyncevgs.synth.geometry import TextureAtlas


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB display values in [0, 1] -> linear."""
    x = np.asarray(x, np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB display values in [0, 1] (clipped)."""
    x = np.clip(np.asarray(x, np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


def _resize_square(img: np.ndarray, s: int) -> np.ndarray:
    """uint8 [h, w] or [h, w, 3|4] -> sRGB float [s, s, 3] by centre crop + Lanczos resize."""
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 2:
        img = np.stack([img] * 3, -1)
    img = img[..., :3]
    h, w = img.shape[:2]
    m = min(h, w)
    y0, x0 = (h - m) // 2, (w - m) // 2
    pil = Image.fromarray(np.ascontiguousarray(img[y0 : y0 + m, x0 : x0 + m]))
    return np.asarray(pil.resize((s, s), Image.Resampling.LANCZOS), np.float32) / 255.0


def _skimage(name: str, tint: tuple[float, float, float] | None = None) -> Callable[[int, np.random.Generator], np.ndarray]:
    def make(s: int, rng: np.random.Generator) -> np.ndarray:
        import skimage.data

        img = _resize_square(getattr(skimage.data, name)(), s)
        if tint is not None:  # gray images get a colour so that colour fidelity is tested everywhere
            img = img * np.asarray(tint, np.float32)
        return img

    return make


def _fractal_noise(s: int, rng: np.random.Generator, octaves: int = 5) -> np.ndarray:
    """Tileable value noise in [0, 1], [s, s]."""
    out = np.zeros((s, s), np.float32)
    amp, tot = 1.0, 0.0
    for o in range(octaves):
        n = 4 << o
        grid = rng.uniform(0, 1, (n, n)).astype(np.float32)
        # tileable bilinear upsampling by wrapping
        xs = np.arange(s) * n / s
        i0 = np.floor(xs).astype(int)
        f = (xs - i0).astype(np.float32)
        f = f * f * (3 - 2 * f)
        i1 = (i0 + 1) % n
        rows = grid[i0][:, i0] * (1 - f)[None, :] + grid[i0][:, i1] * f[None, :]
        rows2 = grid[i1][:, i0] * (1 - f)[None, :] + grid[i1][:, i1] * f[None, :]
        out += amp * (rows * (1 - f)[:, None] + rows2 * f[:, None])
        tot += amp
        amp *= 0.55
    return out / tot


def _noise(s: int, rng: np.random.Generator) -> np.ndarray:
    c = np.stack([_fractal_noise(s, rng) for _ in range(3)], -1)
    return np.clip((c - 0.5) * 1.6 + 0.5, 0, 1)


def _checker(s: int, rng: np.random.Generator) -> np.ndarray:
    n = 8
    y, x = np.mgrid[0:s, 0:s] * n // s
    cols = rng.uniform(0.1, 0.95, (n, n, 3)).astype(np.float32)
    base = cols[y, x]
    return np.where(((x + y) % 2 == 0)[..., None], base, 0.92 - 0.8 * base)


def _stripes(s: int, rng: np.random.Generator) -> np.ndarray:
    """Stripes of varying widths down to 1/128 of the texture, random colours (fine high-frequency detail)."""
    img = np.zeros((s, s, 3), np.float32)
    x = 0
    while x < s:
        w = int(rng.choice([1, 2, 3, 4, 6, 8, 12, 16]) * s // 256) or 1
        img[:, x : x + w] = rng.uniform(0.05, 0.95, 3)
        x += w
    return img


def _text(s: int, rng: np.random.Generator) -> np.ndarray:
    """Coloured lines of text on a light background (the hardest detail to deblur)."""
    bg = tuple(int(v) for v in rng.integers(200, 250, 3))
    pil = Image.new("RGB", (s, s), bg)
    draw = ImageDraw.Draw(pil)
    try:
        font = ImageFont.load_default(size=max(8, s // 20))
    except TypeError:  # older Pillow without sized default font
        font = ImageFont.load_default()
    words = "ASYNC EVENT GAUSSIAN SPLAT blur sharp 0123456789 colour motion clock drift shelf desk room".split()
    y = 4
    step = max(10, s // 16)
    while y < s - step:
        line = " ".join(rng.choice(words, 6))
        col = tuple(int(v) for v in rng.integers(0, 150, 3))
        draw.text((4, y), line, fill=col, font=font)
        y += step
    return np.asarray(pil, np.float32) / 255.0


def _wood(s: int, rng: np.random.Generator) -> np.ndarray:
    n = _fractal_noise(s, rng, 4)
    y = np.mgrid[0:s, 0:s][0] / s
    ring = 0.5 + 0.5 * np.sin(2 * np.pi * (12 * y + 3 * n))
    a, b = np.array([0.55, 0.33, 0.15], np.float32), np.array([0.8, 0.58, 0.33], np.float32)
    return a + (b - a) * ring[..., None].astype(np.float32)


def _bricks_colored(s: int, rng: np.random.Generator) -> np.ndarray:
    img = np.full((s, s, 3), 0.8, np.float32)
    rows, cols = 8, 4
    bh, bw = s // rows, s // cols
    for r in range(rows):
        off = (bw // 2) * (r % 2)
        for c in range(-1, cols + 1):
            x0 = c * bw + off
            col = np.array([0.55, 0.22, 0.12]) * rng.uniform(0.7, 1.2) + rng.uniform(-0.05, 0.05, 3)
            xs = np.arange(x0 + 2, x0 + bw - 2) % s
            img[r * bh + 2 : (r + 1) * bh - 2][:, xs] = np.clip(col, 0, 1)
    return img


# name -> factory(size, rng) returning sRGB [s, s, 3] in [0, 1]
TEXTURES: dict[str, Callable[[int, np.random.Generator], np.ndarray]] = {
    "astronaut": _skimage("astronaut"),
    "chelsea": _skimage("chelsea"),
    "coffee": _skimage("coffee"),
    "rocket": _skimage("rocket"),
    "hubble": _skimage("hubble_deep_field"),
    "ihc": _skimage("immunohistochemistry"),
    "colorwheel": _skimage("colorwheel"),
    "brick": _skimage("brick", (0.9, 0.6, 0.45)),
    "grass": _skimage("grass", (0.45, 0.8, 0.35)),
    "gravel": _skimage("gravel", (0.75, 0.7, 0.6)),
    "page": _skimage("page", (1.0, 0.95, 0.85)),
    "noise": _noise,
    "checker": _checker,
    "stripes": _stripes,
    "text": _text,
    "wood": _wood,
    "bricks": _bricks_colored,
}


def make_atlas(names: list[str], size: int, seed: int) -> TextureAtlas:
    """Build the mip-mapped linear atlas of the named textures (order = texture index)."""
    imgs = []
    for k, name in enumerate(names):
        if name not in TEXTURES:
            raise InputError(f"unknown texture {name!r} (known: {', '.join(TEXTURES)})")
        rng = np.random.default_rng([seed, k])
        imgs.append(srgb_to_linear(TEXTURES[name](size, rng)))
    return TextureAtlas.build(imgs, names)
