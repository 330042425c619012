"""What the ray caster renders: a soup of textured primitives (parallelograms, axis-aligned boxes,
spheres) packed into the flat arrays its numba kernel reads, and the textures' mip pyramids.

Metres and the world frame of CONVENTIONS.md; ``asyncevgs.synth.raycast`` renders them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from asyncevgs.errors import InputError

QUAD, BOX, SPHERE = 0, 1, 2
Vec3 = tuple[float, float, float] | np.ndarray | list[float]
NPARAM = 16


@dataclass
class Geometry:
    """Primitive soup. ``params`` rows [P, 16] (float64):

    - quad (parallelogram o + a u + b v, a, b in [0, 1]): o(3) n(3) A(3) B(3) with a = (p-o).A, b = (p-o).B;
    - box: min(3) max(3);
    - sphere: centre(3) radius(1).

    ``uvscale`` [P, 2]: texture repeats (quad: over each edge; box: per metre; sphere: around / top to
    bottom). ``density`` [P]: repeats per metre (for the mip footprint). ``tex`` [P] texture index,
    ``tint`` [P, 3] linear multiplier of the albedo.
    """

    kind: list[int] = field(default_factory=list)
    params: list[np.ndarray] = field(default_factory=list)
    uvscale: list[tuple[float, float]] = field(default_factory=list)
    density: list[float] = field(default_factory=list)
    tex: list[int] = field(default_factory=list)
    tint: list[tuple[float, float, float]] = field(default_factory=list)

    def add_quad(
        self, o: Vec3, u: Vec3, v: Vec3, tex: int, su: float = 1.0, sv: float = 1.0, tint: Vec3 = (1.0, 1.0, 1.0)
    ) -> None:
        """Parallelogram with corner ``o`` and edges ``u``, ``v`` (metres); texture repeated su x sv times."""
        o, u, v = (np.asarray(a, np.float64) for a in (o, u, v))
        n = np.cross(u, v)
        nn = float(n @ n)
        if nn < 1e-18:
            raise InputError("add_quad: degenerate parallelogram")
        A = np.cross(v, n) / nn
        B = np.cross(n, u) / nn
        p = np.zeros(NPARAM)
        p[0:3], p[3:6], p[6:9], p[9:12] = o, n / np.sqrt(nn), A, B
        self._add(QUAD, p, (su, sv), max(su / np.linalg.norm(u), sv / np.linalg.norm(v)), tex, tint)

    def add_box(self, lo: Vec3, hi: Vec3, tex: int, density: float = 1.0, tint: Vec3 = (1.0, 1.0, 1.0)) -> None:
        """Axis-aligned box [lo, hi] (metres); texture repeated ``density`` times per metre on every face."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        if np.any(hi <= lo):
            raise InputError(f"add_box: empty box {lo} .. {hi}")
        p = np.zeros(NPARAM)
        p[0:3], p[3:6] = lo, hi
        self._add(BOX, p, (density, density), density, tex, tint)

    def add_sphere(self, c: Vec3, r: float, tex: int, su: float = 2.0, sv: float = 1.0, tint: Vec3 = (1.0, 1.0, 1.0)) -> None:
        """Sphere of radius ``r`` at ``c``; texture wrapped su times around, sv times pole to pole."""
        p = np.zeros(NPARAM)
        p[0:3], p[3] = np.asarray(c, np.float64), r
        self._add(SPHERE, p, (su, sv), max(su / (2 * np.pi * r), sv / (np.pi * r)), tex, tint)

    def _add(self, kind: int, p: np.ndarray, uv: tuple[float, float], dens: float, tex: int, tint: Vec3) -> None:
        self.kind.append(kind)
        self.params.append(p)
        self.uvscale.append(uv)
        self.density.append(float(dens))
        self.tex.append(int(tex))
        self.tint.append(tuple(float(t) for t in tint))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(kind [P], params [P, 16], uvscale [P, 2], density [P], tex [P], tint [P, 3]) for the kernel."""
        return (
            np.asarray(self.kind, np.int64),
            np.stack(self.params).astype(np.float64),
            np.asarray(self.uvscale, np.float64),
            np.asarray(self.density, np.float64),
            np.asarray(self.tex, np.int64),
            np.asarray(self.tint, np.float64),
        )


@dataclass
class TextureAtlas:
    """Mip pyramids of square RGB textures, linear float32, packed flat for numba.

    ``texels`` flat [sum], ``offsets`` [T, L] int64 into it, ``sizes`` [L] (size of level l = S >> l)."""

    texels: np.ndarray
    offsets: np.ndarray
    sizes: np.ndarray
    names: list[str]

    @staticmethod
    def build(images: list[np.ndarray], names: list[str]) -> TextureAtlas:
        """images: each [S, S, 3] float32 linear, S a power of two, all the same size."""
        s = images[0].shape[0]
        if s & (s - 1) or any(im.shape != (s, s, 3) for im in images):
            raise InputError("TextureAtlas: textures must all be [S, S, 3] with S a power of two")
        levels = int(np.log2(s)) - 1  # down to 4x4
        sizes = np.array([s >> lv for lv in range(levels)], np.int64)
        chunks, offsets, off = [], np.zeros((len(images), levels), np.int64), 0
        for ti, im in enumerate(images):
            cur = im.astype(np.float32)
            for lv in range(levels):
                offsets[ti, lv] = off
                chunks.append(cur.ravel())
                off += cur.size
                if lv + 1 < levels:
                    cur = 0.25 * (cur[0::2, 0::2] + cur[1::2, 0::2] + cur[0::2, 1::2] + cur[1::2, 1::2])
        return TextureAtlas(np.concatenate(chunks), offsets, sizes, list(names))

    def index(self, name: str) -> int:
        return self.names.index(name)
