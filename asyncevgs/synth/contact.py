"""Contact sheet: one PNG that shows a person what a simulated scene looks like."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from asyncevgs.events.base import Events


def event_image(events: Events, width: int, height: int) -> np.ndarray:
    """Events as an RGB uint8 image [H, W, 3]: white background, ON red, OFF blue (by net count)."""
    cnt = np.zeros(height * width, np.int32)
    np.add.at(cnt, events.y.astype(np.int64) * width + events.x.astype(np.int64), events.p.astype(np.int32))
    cnt = cnt.reshape(height, width)
    img = np.full((height, width, 3), 255, np.uint8)
    img[cnt > 0] = (220, 30, 30)
    img[cnt < 0] = (30, 60, 220)
    return img


def contact_sheet(tiles: list[tuple[str, np.ndarray]], tile_height: int = 180) -> np.ndarray:
    """Lay labelled images ([H, W] or [H, W, 3] uint8) side by side, scaled to ``tile_height``."""
    ims = []
    for label, arr in tiles:
        if arr.ndim == 2:
            arr = np.stack([arr] * 3, -1)
        im = Image.fromarray(np.ascontiguousarray(arr))
        w = max(1, round(im.width * tile_height / im.height))
        im = im.resize((w, tile_height), Image.Resampling.NEAREST if im.height < tile_height else Image.Resampling.LANCZOS)
        canvas = Image.new("RGB", (w, tile_height + 16), (255, 255, 255))
        canvas.paste(im, (0, 16))
        ImageDraw.Draw(canvas).text((3, 2), label, fill=(0, 0, 0))
        ims.append(canvas)
    out = Image.new("RGB", (sum(i.width for i in ims) + 4 * (len(ims) - 1), tile_height + 16), (255, 255, 255))
    x = 0
    for i in ims:
        out.paste(i, (x, 0))
        x += i.width + 4
    return np.asarray(out)
