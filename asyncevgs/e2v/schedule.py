"""Defaults of the E2V stage's thinned schedule (``stream.sparse_steps``), in one place for the
library (``run.E2VRunConfig``), the CLI (``asyncevgs e2v run``) and the pipeline's option,
without importing torch.

The recurrent network is fed as trained only the last ``FINE_WINDOWS`` windows before each written
frame; the windows farther from a frame are merged ``MERGE_FACTOR`` at a time into one network input
(``FAR_WINDOWS = "merge"``) or reach the network's input filters only ("filters"), which integrate
every event either way. The clean network's mirror ensemble runs on the last ``ENSEMBLE_WINDOWS``
fine windows (None: all), its mirrored copies started from the mirror images of the unflipped copy's
state. Measured on the held-out 3D scenes at 33 frames/s (``bench/e2v_schedule.py``, session 16 in
``weights/MODEL_CARD.md``): clean -0.004 SSIM against every window, realistic -0.001.
"""

from __future__ import annotations

from typing import Literal

FarMode = Literal["merge", "filters"]

FINE_WINDOWS: int | None = 8  # None: every window, as trained (2-6x the time)
FAR_WINDOWS: FarMode = "merge"
MERGE_FACTOR: int = 16
ENSEMBLE_WINDOWS: int | None = None  # of the fine windows, the last ones the mirror ensemble runs on (None: all)
