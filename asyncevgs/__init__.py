"""asyncevgs: 3D Gaussian Splatting from motion-blurred RGB frames and an unsynchronised event camera.

Data flows one way: capture -> event frames (`e2v`) -> poses (`poses`) -> splats (`train`) ->
metrics (`evaluate`). Conventions (cameras, quaternions, events, renders) are in CONVENTIONS.md.
"""

import os

# Idle OpenMP workers (torch's) spin by default and starve numba's on a 2-core machine: a render step
# took 104 ms with spinning against 66 ms passive. Takes effect only if torch is not imported yet.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from asyncevgs.errors import AsyncEvGSError, InputError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["AsyncEvGSError", "InputError", "__version__"]
