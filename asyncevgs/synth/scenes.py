"""Scene presets: geometry, textures, lighting and where the handheld sweep goes.

World frame: x right, y down (gravity +y), z forward from the sweep's start, metres, so that a camera
at the origin with identity rotation looks into the scene (OpenCV camera convention). Each preset is a
pure function of the seed (object placement jitter, procedural textures).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from asyncevgs.errors import InputError
from asyncevgs.synth.geometry import Geometry
from asyncevgs.synth.raycast import Lighting, Renderer
from asyncevgs.synth.textures import make_atlas


@dataclass
class ScenePreset:
    """A built scene plus the sweep it is filmed with."""

    name: str
    description: str
    geometry: Geometry
    textures: list[str]  # texture names, index = texture id in the geometry
    lighting: Lighting
    path_start: tuple[float, float, float]  # camera centre at the start of the sweep (metres)
    path_end: tuple[float, float, float]  # camera centre at the end of the sweep
    target: tuple[float, float, float]  # point the camera keeps looking at

    def renderer(self, texture_size: int, seed: int) -> Renderer:
        return Renderer(self.geometry, make_atlas(self.textures, texture_size, seed), self.lighting)


class _Tex:
    """Name -> index registry while building a preset."""

    def __init__(self) -> None:
        self.names: list[str] = []

    def __call__(self, name: str) -> int:
        if name not in self.names:
            self.names.append(name)
        return self.names.index(name)


def _room(rng: np.random.Generator) -> ScenePreset:
    g, T = Geometry(), _Tex()
    g.add_quad((-3.0, 1.0, 0.0), (6.0, 0, 0), (0, 0, 5.0), T("wood"), 3, 2.5)  # floor
    g.add_quad((-3.0, -2.0, 4.5), (6.0, 0, 0), (0, 3.0, 0), T("bricks"), 4, 2)  # back wall
    g.add_quad((-2.5, -2.0, 0.0), (0, 0, 4.5), (0, 3.0, 0), T("noise"), 2, 1.3, (0.9, 0.95, 1.0))  # left wall
    g.add_quad((-0.9, -1.2, 4.49), (1.2, 0, 0), (0, 1.2, 0), T("astronaut"))  # poster
    g.add_quad((0.6, -1.0, 4.49), (1.3, 0, 0), (0, 0.9, 0), T("text"))  # notice board
    g.add_quad((-2.49, -1.3, 1.8), (0, 0, 1.4), (0, 1.0, 0), T("coffee"))  # poster on the side wall
    jx, jz = rng.uniform(-0.15, 0.15, 2)
    g.add_box((-1.4 + jx, 0.2, 2.3 + jz), (-0.6 + jx, 1.0, 3.1 + jz), T("checker"), 2.0)
    g.add_box((0.7, 0.5, 2.0), (1.3, 1.0, 2.6), T("stripes"), 1.5, (1.0, 0.9, 0.8))
    g.add_sphere((0.2 + jx, 0.6, 3.3), 0.4, T("colorwheel"), 2, 1)
    return ScenePreset("room", "room corner: floor, two walls with posters, boxes and a ball", g, T.names,
                       Lighting(), (-0.6, -0.1, 0.0), (0.6, 0.0, 0.2), (0.0, 0.0, 3.2))  # fmt: skip


def _desk(rng: np.random.Generator) -> ScenePreset:
    g, T = Geometry(), _Tex()
    g.add_quad((-1.5, 0.5, 0.5), (3.0, 0, 0), (0, 0, 2.5), T("wood"), 2, 2)  # desk top
    g.add_quad((-2.0, -1.5, 3.0), (4.0, 0, 0), (0, 3.0, 0), T("noise"), 3, 2.25, (1.0, 0.95, 0.85))  # wall, down to the floor
    g.add_quad((-0.9, -0.9, 2.99), (0.8, 0, 0), (0, 0.8, 0), T("chelsea"))
    g.add_quad((0.1, -1.0, 2.99), (1.0, 0, 0), (0, 0.7, 0), T("page"))
    # A sheet of text lying on the desk, a stack of books, a mug-sized box and a ball.
    g.add_quad((-0.5, 0.499, 1.3), (0.6, 0, 0), (0, 0, 0.42), T("text"))
    for k in range(4):
        h0 = 0.5 - 0.06 * (k + 1)
        dx = rng.uniform(-0.03, 0.03)
        g.add_box((0.4 + dx, h0, 1.6), (0.85 + dx, h0 + 0.06, 1.9), T("stripes"), 4.0,
                  tuple(rng.uniform(0.4, 1.0, 3)))  # fmt: skip
    g.add_box((-1.1, 0.2, 1.8), (-0.8, 0.5, 2.1), T("rocket"), 3.0)
    g.add_sphere((0.0, 0.35, 2.3), 0.15, T("ihc"), 2, 1)
    g.add_box((0.9, -0.3, 2.5), (1.0, 0.5, 2.6), T("checker"), 6.0)  # a thin lamp post: occluder, thin lines
    return ScenePreset("desk", "desk with books, objects, a printed page and pictures on the wall", g, T.names,
                       Lighting(direction=(0.2, -1.0, -0.3)), (-0.35, -0.35, 0.2), (0.35, -0.3, 0.35),
                       (0.0, 0.12, 2.1))  # fmt: skip


def _street(rng: np.random.Generator) -> ScenePreset:
    g, T = Geometry(), _Tex()
    g.add_quad((-8.0, 1.6, 0.0), (16.0, 0, 0), (0, 0, 12.0), T("gravel"), 8, 6)  # street
    g.add_quad((-6.0, -5.0, 9.0), (12.0, 0, 0), (0, 6.6, 0), T("brick"), 6, 3.3)  # facade
    g.add_quad((-12.0, -6.0, 14.0), (24.0, 0, 0), (0, 7.6, 0), T("hubble"), 2, 1)  # far backdrop
    for r in range(2):
        for c in range(4):
            x0 = -4.5 + 2.4 * c + rng.uniform(-0.1, 0.1)
            y0 = -4.2 + 2.3 * r
            g.add_box((x0, y0, 8.85), (x0 + 1.3, y0 + 1.5, 9.0), T("checker"), 3.0, (0.6, 0.75, 1.0))  # windows
    g.add_quad((-1.2, -0.2, 8.98), (2.4, 0, 0), (0, 0.6, 0), T("text"), 2, 0.5)  # shop sign
    g.add_box((-2.4, -0.1, 8.7), (-1.4, 1.6, 9.0), T("wood"), 1.5)  # door
    g.add_box((1.9, -3.0, 5.0), (2.0, 1.6, 5.1), T("stripes"), 3.0, (0.5, 0.5, 0.6))  # lamp post
    g.add_sphere((-3.0, 1.0, 6.0), 0.6, T("grass"), 3, 2)  # a round bush
    return ScenePreset("street", "street facade with windows, sign, lamp post, far backdrop", g, T.names,
                       Lighting(direction=(0.5, -0.7, -0.5), background=(0.6, 0.75, 0.95)),
                       (-1.5, -0.2, 0.0), (1.5, -0.3, 0.5), (0.0, -0.8, 9.0))  # fmt: skip


def _shelf(rng: np.random.Generator) -> ScenePreset:
    g, T = Geometry(), _Tex()
    g.add_quad((-3.0, 1.2, 0.0), (6.0, 0, 0), (0, 0, 4.0), T("gravel"), 3, 2, (0.8, 0.8, 0.85))  # floor
    g.add_quad((-3.0, -2.0, 3.2), (6.0, 0, 0), (0, 3.2, 0), T("noise"), 3, 1.6, (0.8, 0.9, 1.0))  # wall
    g.add_box((-1.25, -1.3, 2.0), (1.25, 1.2, 2.05), T("wood"), 1.0)  # back panel
    g.add_box((-1.3, -1.3, 1.6), (-1.25, 1.2, 2.05), T("wood"), 1.0)
    g.add_box((1.25, -1.3, 1.6), (1.3, 1.2, 2.05), T("wood"), 1.0)
    book_tex = ["stripes", "text", "checker", "rocket", "coffee"]
    for s_ in range(3):
        y = -0.6 + 0.6 * s_
        g.add_box((-1.25, y, 1.6), (1.25, y + 0.03, 2.0), T("wood"), 1.0)  # board
        x = -1.2
        while x < 1.1:
            w = float(rng.uniform(0.04, 0.12))
            h = float(rng.uniform(0.3, 0.5))
            if rng.uniform() < 0.12:
                g.add_sphere((x + 0.12, y - 0.12, 1.8), 0.12, T("colorwheel"))
                x += 0.28
                continue
            g.add_box((x, y - h, 1.65), (x + w, y, 1.95), T(book_tex[int(rng.integers(len(book_tex)))]), 4.0,
                      tuple(rng.uniform(0.3, 1.0, 3)))  # fmt: skip
            x += w + 0.01
    g.add_quad((-1.0, -1.25, 1.99), (2.0, 0, 0), (0, 0.6, 0), T("astronaut"), 2, 0.6)
    return ScenePreset("shelf", "bookshelf: many thin books (fine detail), boards, occlusions", g, T.names,
                       Lighting(direction=(-0.3, -0.8, -0.6)), (-0.5, -0.2, -0.7), (0.5, 0.0, -0.55),
                       (0.0, -0.1, 1.8))  # fmt: skip


def _tiny(rng: np.random.Generator) -> ScenePreset:
    g, T = Geometry(), _Tex()
    g.add_quad((-2.0, -1.5, 3.0), (4.0, 0, 0), (0, 3.0, 0), T("astronaut"), 1, 1)
    g.add_box((-0.6, -0.2, 2.0), (0.0, 0.6, 2.5), T("checker"), 2.0)
    g.add_sphere((0.7, 0.2, 2.2), 0.35, T("noise"), 2, 1)
    return ScenePreset("tiny", "test scene: one poster, a box, a ball", g, T.names, Lighting(),
                       (-0.2, 0.0, 0.0), (0.2, 0.0, 0.05), (0.0, 0.0, 2.6))  # fmt: skip


# textures of the clutter preset: every texture except the two pictures that the planar E2V generator
# holds out for evaluation (chelsea, gravel), so scenes with those stay unseen by a model trained on it
CLUTTER_TEXTURES = ("astronaut", "coffee", "rocket", "hubble", "ihc", "colorwheel", "brick", "grass", "page",
                    "noise", "checker", "stripes", "text", "wood", "bricks")  # fmt: skip


def _clutter(rng: np.random.Generator, fine: bool = False) -> ScenePreset:
    """A random room of random size with random boxes, balls, posters and thin posts, random light and sweep.

    Training data (the E2V network learns on it, see ``asyncevgs/e2v/weights/MODEL_CARD.md``), not a
    benchmark scene: its layout changes completely with the seed, unlike the other presets' jitter.
    ``fine``: the same room (same draws) plus fine regular structure drawn after it (:func:`_fine_structure`)."""
    g, T = Geometry(), _Tex()

    def tex() -> int:
        return T(str(rng.choice(CLUTTER_TEXTURES)))

    def tint() -> tuple[float, float, float]:
        return tuple(float(v) for v in rng.uniform(0.45, 1.0, 3))

    def reps(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    depth = reps(2.2, 10.0)  # back wall distance, metres
    floor = float(rng.uniform(0.6, 1.8))  # floor below the camera (y down)
    half = depth * float(rng.uniform(0.45, 0.9))  # half width of the room
    top = floor - depth * float(rng.uniform(0.5, 0.9))  # top edge of the walls
    g.add_quad((-half, floor, 0.0), (2 * half, 0, 0), (0, 0, depth), tex(), reps(1, 8), reps(1, 8), tint())  # floor
    g.add_quad((-half, top, depth), (2 * half, 0, 0), (0, floor - top, 0), tex(), reps(1, 6), reps(1, 4), tint())  # back wall
    for side in (-1.0, 1.0):
        if rng.uniform() < 0.5:
            g.add_quad((side * half, top, 0.0), (0, 0, depth), (0, floor - top, 0), tex(), reps(1, 6), reps(1, 4), tint())
    for _ in range(int(rng.integers(0, 4))):  # posters on the back wall
        w = depth * float(rng.uniform(0.1, 0.35))
        h = w * float(rng.uniform(0.5, 1.4))
        x, y = float(rng.uniform(-half, half - w)), float(rng.uniform(top, floor - h))
        g.add_quad((x, y, depth - 0.01), (w, 0, 0), (0, h, 0), tex())
    n_obj = int(rng.integers(2, 10))
    for _ in range(n_obj):  # objects between 30 % and 95 % of the way to the back wall, on the floor or floating
        z = depth * float(rng.uniform(0.3, 0.95))
        size = z * float(rng.uniform(0.04, 0.25))
        x = float(rng.uniform(-0.5, 0.5)) * z
        y_bottom = floor if rng.uniform() < 0.6 else floor - float(rng.uniform(0.2, 1.0)) * (floor - top)
        if rng.uniform() < 0.3:
            g.add_sphere((x, y_bottom - size, z), size, tex(), reps(1, 4), reps(1, 2), tint())
        else:
            sx, sy, sz = (size * float(rng.uniform(0.3, 1.5)) for _ in range(3))
            g.add_box((x - sx, y_bottom - 2 * sy, z - sz), (x + sx, y_bottom, z + sz), tex(), reps(0.5, 8) / size, tint())
    if rng.uniform() < 0.5:  # a thin post near the camera: occlusions and fine lines
        z = depth * float(rng.uniform(0.15, 0.4))
        x = float(rng.uniform(-0.3, 0.3)) * z
        w = z * float(rng.uniform(0.01, 0.04))
        g.add_box((x - w, top, z - w), (x + w, floor, z + w), tex(), 4.0 / w, tint())
    light = Lighting(direction=(float(rng.uniform(-0.7, 0.7)), -float(rng.uniform(0.4, 1.0)), -float(rng.uniform(0.1, 0.8))),
                     ambient=float(rng.uniform(0.2, 0.5)), diffuse=float(rng.uniform(0.4, 0.8)),
                     background=tuple(float(v) for v in rng.uniform(0.3, 0.9, 3)))  # fmt: skip
    sweep = depth * float(rng.uniform(0.04, 0.15))  # half the sideways travel of the sweep
    y0 = -float(rng.uniform(-0.1, 0.3)) * floor
    start = (-sweep, y0, 0.0)
    end = (sweep, y0 + float(rng.uniform(-0.1, 0.1)) * sweep, float(rng.uniform(0.0, 0.15)) * depth)
    if rng.uniform() < 0.5:
        start, end = end, start
    target = (float(rng.uniform(-0.1, 0.1)) * depth, 0.5 * (y0 + 0.5 * (floor + top)), depth * float(rng.uniform(0.5, 0.8)))
    if fine:  # drawn last, so the room is the clutter preset's of the same seed
        _fine_structure(g, rng, tex, tint, depth, half, floor, top)
        return ScenePreset("clutter-fine", "random room with random objects plus racks of thin boxes, grids of panels "
                           "and slatted screens (E2V training data)", g, T.names, light, start, end, target)  # fmt: skip
    return ScenePreset("clutter", "random room with random objects (E2V training data)", g, T.names, light, start, end, target)


def _fine_structure(g: Geometry, rng: np.random.Generator, tex: Callable[[], int], tint: Callable[[], tuple[float, float, float]],
                    depth: float, half: float, floor: float, top: float) -> None:  # fmt: skip
    """Regular fine detail that plain clutter rooms rarely show: one to three of a rack of boards with
    rows of thin boxes standing on them, a grid of panels standing out from the back wall, and a
    screen of thin slats. Sizes scale with the room (``depth`` metres to the back wall, y down)."""
    kinds = [k for k in ("rack", "grid", "slats") if rng.uniform() < 0.5] or [str(rng.choice(["rack", "grid", "slats"]))]
    for kind in kinds:
        if kind == "rack":
            z = depth * float(rng.uniform(0.35, 0.85))
            w = z * float(rng.uniform(0.3, 0.8))
            x0 = float(rng.uniform(-0.45, 0.45)) * z - 0.5 * w
            d = z * float(rng.uniform(0.05, 0.12))
            rows = int(rng.integers(1, 4))
            row_h = min(z * float(rng.uniform(0.08, 0.2)), (floor - top) / (rows + 0.5))
            y_base = floor - float(rng.uniform(0.0, 0.3)) * (floor - top)
            board = tex()
            for r in range(rows):
                y = y_base - r * row_h
                g.add_box((x0, y - 0.03 * row_h, z - d), (x0 + w, y, z + d), board, 2.0 / row_h, tint())
                x, tx = x0, [tex() for _ in range(int(rng.integers(1, 5)))]
                while x < x0 + w - 0.02 * w:
                    bw = w * float(rng.uniform(0.01, 0.05))
                    bh = row_h * float(rng.uniform(0.55, 0.95))
                    g.add_box((x, y - 0.03 * row_h - bh, z - 0.8 * d), (min(x + bw, x0 + w), y - 0.03 * row_h, z + 0.8 * d),
                              tx[int(rng.integers(len(tx)))], 4.0 / row_h, tint())  # fmt: skip
                    x += bw + w * float(rng.uniform(0.0, 0.012))
        elif kind == "grid":
            nr, nc = int(rng.integers(1, 4)), int(rng.integers(2, 7))
            gw = 2 * half * float(rng.uniform(0.3, 0.8))
            gh = (floor - top) * float(rng.uniform(0.3, 0.7))
            gx, gy = float(rng.uniform(-half, half - gw)), float(rng.uniform(top, floor - gh))
            cw, ch = gw / nc, gh / nr
            fill = float(rng.uniform(0.5, 0.85))  # share of a cell a panel covers
            t, c_ = tex(), tint()
            out = depth * float(rng.uniform(0.005, 0.03))
            for r in range(nr):
                for c in range(nc):
                    px = gx + c * cw + 0.5 * (1 - fill) * cw + float(rng.uniform(-0.03, 0.03)) * cw
                    py = gy + r * ch + 0.5 * (1 - fill) * ch
                    g.add_box(
                        (px, py, depth - out - 0.01), (px + fill * cw, py + fill * ch, depth - 0.01), t, 2.0 / (fill * cw), c_
                    )
        elif kind == "slats":
            z = depth * float(rng.uniform(0.2, 0.6))
            w = z * float(rng.uniform(0.3, 0.9))
            h = min(z * float(rng.uniform(0.2, 0.6)), floor - top)
            x0 = float(rng.uniform(-0.4, 0.4)) * z - 0.5 * w
            y1 = floor - float(rng.uniform(0.0, 0.4)) * (floor - h - top)
            n = int(rng.integers(5, 25))
            pitch = w / n
            sw = pitch * float(rng.uniform(0.2, 0.7))
            t, c_ = tex(), tint()
            vertical = rng.uniform() < 0.6
            for k in range(n):
                if vertical:
                    g.add_box((x0 + k * pitch, y1 - h, z), (x0 + k * pitch + sw, y1, z + sw), t, 4.0 / sw, c_)
                else:
                    yk = y1 - h + k * h / n
                    g.add_box((x0, yk, z), (x0 + w, yk + sw * h / w, z + sw), t, 4.0 / (sw * h / w), c_)
        else:
            raise InputError(f"unknown structure {kind!r}")


PRESETS: dict[str, Callable[[np.random.Generator], ScenePreset]] = {
    "room": _room,
    "desk": _desk,
    "street": _street,
    "shelf": _shelf,
    "tiny": _tiny,
    "clutter": _clutter,
    "clutter-fine": lambda rng: _clutter(rng, fine=True),
}


def build_preset(name: str, seed: int) -> ScenePreset:
    """Build preset ``name`` (see :data:`PRESETS`) with placement jitter from ``seed``."""
    if name not in PRESETS:
        raise InputError(f"unknown scene preset {name!r} (known: {', '.join(PRESETS)})")
    return PRESETS[name](np.random.default_rng([seed, 1]))
