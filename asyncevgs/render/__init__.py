"""Differentiable Gaussian rasterization with gsplat 1.5.3's interface.

``rasterization()`` sends CUDA tensors to gsplat and CPU tensors to our numba kernels (tile
binning, front-to-back compositing and an explicit backward, both cores); ``backend="torch"``
selects the pure-torch reference. :class:`DefaultStrategyFixed` is gsplat's densification strategy
with its 1.5.3 opacity-reset bug fixed.
"""

from asyncevgs.render.rasterize import rasterization
from asyncevgs.render.sh import spherical_harmonics

__all__ = ["rasterization", "spherical_harmonics", "DefaultStrategyFixed"]


def __getattr__(name: str):
    # strategy imports gsplat (CPU-safe, ~1.5 s); load it only when asked for
    if name == "DefaultStrategyFixed":
        from asyncevgs.render.strategy import DefaultStrategyFixed

        return DefaultStrategyFixed
    raise AttributeError(name)
