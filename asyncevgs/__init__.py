"""asyncevgs: 3D Gaussian Splatting from motion-blurred RGB frames and an unsynchronised event camera.

Data flows one way: capture -> event frames (`e2v`) -> poses (`poses`) -> splats (`train`) ->
metrics (`evaluate`). Conventions (cameras, quaternions, events, renders) are in CONVENTIONS.md.
"""

from asyncevgs.errors import AsyncEvGSError, InputError

__version__ = "0.1.0"
__all__ = ["AsyncEvGSError", "InputError", "__version__"]
