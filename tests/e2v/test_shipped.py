"""The shipped networks: the general one beats raw event integration on held-out noisy sequences; the
clean one is picked for a clean 3D scene and beats the general one and the filter there, more so
with the filter fused in (scored as ``e2v run`` reconstructs)."""

from __future__ import annotations

import numpy as np

from asyncevgs.e2v.checkpoint import SHIPPED_CLEAN_WEIGHTS, SHIPPED_WEIGHTS, load_shipped
from asyncevgs.e2v.evaluate import reconstruct_hpf, reconstruct_learned, score
from asyncevgs.e2v.models import FireNet
from asyncevgs.e2v.training.data import SequenceConfig, make_sequence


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


def test_shipped_clean_network_is_picked_for_and_sharper_on_a_clean_3d_scene(tmp_path) -> None:
    """A clean ``room`` scene (a preset neither network trained on, seed 7100, 64x36, 0.6 s), scored as
    ``e2v run --method learned`` runs it over every window (``evaluate.reconstruct_as_run``, streamed from
    the event file; and with the default thinned schedule):
    the gate picks the clean network, which (mirror ensemble, unblended) beats the general one and the
    1 Hz filter there; the blended 0.5 Hz filter (``fusion.py``, default weight) raises its score further."""
    from asyncevgs.cli import main
    from asyncevgs.e2v.evaluate import reconstruct_as_run
    from asyncevgs.e2v.run import E2VRunConfig
    from asyncevgs.e2v.training.data3d import load_scene_stream
    from asyncevgs.events import open_events

    assert SHIPPED_CLEAN_WEIGHTS.stat().st_size < 3_000_000
    root = tmp_path / "room"
    args = [
        "simulate",
        "--preset",
        "room",
        "--width",
        "64",
        "--height",
        "36",
        "--duration",
        "0.6",
        "--seed",
        "7100",
        "--noise",
        "clean",
    ]
    assert main([*args, "--out", str(root), "--quiet"]) == 0
    s = load_scene_stream(root)
    with open_events(s.events_path, s.width, s.height) as rd:  # every window (the model card's protocol)
        run = reconstruct_as_run(rd, s.width, s.height, s.times_us, s.threshold, E2VRunConfig(fine_windows=None))
    thin = reconstruct_as_run(s.events, s.width, s.height, s.times_us, s.threshold)  # e2v run's default schedule
    general = reconstruct_as_run(s.events, s.width, s.height, s.times_us, s.threshold, E2VRunConfig(network="general"))
    assert run.gate.choice == run.network == "clean" and run.meta["ensemble"] == "flips" and general.network == "general"
    ssim = {k: score(v, s.gt, 20)["ssim"] for k, v in (("run", run.images), ("clean", run.unfused), ("general", general.images))}
    hpf = score(reconstruct_hpf(s.events, s.width, s.height, s.times_us, 1.0, s.threshold), s.gt, 20)["ssim"]
    assert ssim["clean"] > ssim["general"] + 0.03 and ssim["clean"] > hpf + 0.02, (ssim, hpf)
    assert ssim["run"] > ssim["clean"] + 0.004, ssim
    # the thinned default (stream.sparse_steps: 8 fine windows per frame here) stays within 0.003 of it
    assert thin.meta["windows"]["fine_windows"] == 8 and abs(score(thin.images, s.gt, 20)["ssim"] - ssim["run"]) < 0.003
