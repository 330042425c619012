"""Synthetic asynchronous RGB + event scenes with ground truth (``asyncevgs simulate``).

Modules: ``esim`` (event camera model), ``raycast`` (renderer independent of the Gaussian
rasterizer), ``textures``, ``scenes`` (presets), ``rig`` (cameras, clocks, extrinsic), ``trajectory``,
``simulate`` (writes a scene folder), ``contact`` (contact sheet), ``cli``.
"""
