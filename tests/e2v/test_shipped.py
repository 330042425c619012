"""The shipped weights load and beat raw event integration on held-out noisy sequences."""

from __future__ import annotations

import numpy as np

from asyncevgs.e2v.checkpoint import SHIPPED_WEIGHTS, load_shipped
from asyncevgs.e2v.data import SequenceConfig, make_sequence
from asyncevgs.e2v.evaluate import reconstruct_hpf, reconstruct_learned, score
from asyncevgs.e2v.models import FireNet


def test_shipped_weights_beat_raw_integration_under_noise() -> None:
    assert SHIPPED_WEIGHTS.stat().st_size < 3_000_000  # "a few MB at most"
    model = load_shipped()
    assert isinstance(model, FireNet) and not model.training
    cfg = SequenceConfig(width=48, height=48, num_windows=12, noise="realistic", events_per_pixel=(0.35, 0.35))
    learned, raw = [], []
    for seed in range(4):
        q = make_sequence(seed, cfg, "heldout")
        n = int(0.35 * 48 * 48)
        learned.append(score(reconstruct_learned(model, q.events, 48, 48, q.t_end_us, n), q.gt, 2)["ssim"])
        raw.append(score(reconstruct_hpf(q.events, 48, 48, q.t_end_us, 0.0, q.threshold), q.gt, 2)["ssim"])
    assert np.mean(learned) > np.mean(raw) + 0.03
