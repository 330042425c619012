"""The thinned schedule (``stream.sparse_steps``): which windows reach the network and how, the mirror
ensemble on the fine windows only, and ``e2v run``'s options for it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from asyncevgs.e2v.ensemble import FLIPS, FlipEnsemble
from asyncevgs.e2v.evaluate import reconstruct_as_run
from asyncevgs.e2v.models import FireNet, FireNetConfig
from asyncevgs.e2v.run import E2VRunConfig, check_config
from asyncevgs.e2v.stream import NetworkReconstructor, Output, Step, reconstruct_stream, sparse_steps
from asyncevgs.e2v.training.data import SequenceConfig, make_sequence
from asyncevgs.errors import InputError
from asyncevgs.events.base import Events

W, H = 40, 30


def _events(n: int, t0: int) -> Events:
    t = np.arange(t0, t0 + n, dtype=np.int64)
    return Events(t % W, (t // W) % H, t, np.where(t % 3 == 0, 1, -1))


def _steps(n: int, outs: set[int], per: int = 5) -> list[Step]:
    """n windows of ``per`` events; an image after the windows in ``outs``."""
    return [
        Step(_events(per, k * per), k * per + per, Output(k * per + per, 0, k * per + per, per) if k in outs else None)
        for k in range(n)
    ]


def _kinds(steps: list[Step]) -> list[tuple[str, int, bool]]:
    return [(s.kind, s.windows, s.out is not None) for s in steps]


@pytest.mark.parametrize("far", ["filters", "merge"])
@pytest.mark.parametrize("fine", [1, 2, 3, 5])
def test_sparse_keeps_the_last_windows_before_each_image_and_every_event(far: str, fine: int) -> None:
    outs = {3, 4, 12, 20}
    base = _steps(24, outs)
    got = list(sparse_steps(iter(base), fine, far, merge_factor=3))  # type: ignore[arg-type]
    assert sum(s.windows for s in got) == 24  # every window accounted for ...
    ev = Events.concatenate([s.events for s in got])
    assert np.array_equal(ev.t, np.arange(24 * 5))  # ... with every event once, in order
    assert [s.out for s in got if s.out is not None] == [s.out for s in base if s.out is not None]
    # window k is fine iff one of the windows k .. k + fine - 1 has an image after it (the rest are far)
    k = 0
    for s in got:
        near = any(j in outs for j in range(k, k + fine))
        if s.kind == "fine":
            assert s.windows == 1 and near, (k, s)
        else:
            after = k > max(outs)  # after the last image: "filters" in either mode
            assert not near and s.kind == ("coarse" if far == "merge" and not after else "filters")
            assert s.windows <= (3 if far == "merge" else 1)
            assert s.t_in == base[k + s.windows - 1].t_in  # a merged window is read at its last window's end
        k += s.windows
    assert got[-1].kind == "filters" and got[-1].out is None  # after the last image: nothing reads them


def test_sparse_none_is_the_schedule_itself_and_bad_options_are_refused() -> None:
    base = _steps(6, {2, 5})
    assert list(sparse_steps(iter(base), None)) == base
    with pytest.raises(InputError):
        list(sparse_steps(iter(base), 0))
    with pytest.raises(InputError):
        list(sparse_steps(iter(base), 2, "skip"))  # type: ignore[arg-type]
    for bad in (dict(fine_windows=0), dict(merge_factor=0), dict(far_windows="skip")):
        with pytest.raises(InputError):
            check_config(E2VRunConfig(**bad))  # type: ignore[arg-type]


def test_an_image_after_an_empty_interval_keeps_the_windows_before_it_fine() -> None:
    base = _steps(6, {5})
    empty = Step(None, 31, Output(31, 31, 32, 0))
    got = list(sparse_steps(iter(base[:5] + [empty]), 2, "filters"))
    assert _kinds(got) == [("filters", 1, False)] * 3 + [("fine", 1, False), ("fine", 1, False), ("fine", 1, True)]


class _Counting(torch.nn.Module):
    """A model wrapper that counts its calls and the batch it saw."""

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.model, self.cfg, self.num_bins, self.batches = model, model.cfg, model.num_bins, []

    def forward(self, x, state=None):
        self.batches.append(int(x.shape[0]))
        return self.model(x, state)


@pytest.fixture()
def net() -> FireNet:
    torch.manual_seed(0)
    return FireNet(FireNetConfig(final_activation="sigmoid", hpf_inputs=(1.0, 10.0))).eval()


def test_ensemble_runs_on_fine_windows_from_the_mirrored_plain_state(net: FireNet) -> None:
    inner = _Counting(net)
    ens = FlipEnsemble(inner)
    g = torch.Generator().manual_seed(1)
    xs = [torch.randn(1, 7, 12, 20, generator=g) for _ in range(3)]
    with torch.no_grad():
        p0, s0 = ens.plain(xs[0])
        assert torch.equal(p0, net(xs[0])[0])  # the unflipped copy alone is the network
        p1, s1 = ens(xs[1], s0)  # mirrored copies start from the mirror images of the plain state
        want = []
        for f in FLIPS:
            fl = (lambda t: torch.flip(t, f)) if f else (lambda t: t)
            want.append(fl(net(fl(xs[1]), [fl(s) for s in s0])[0]))
        assert torch.allclose(p1, torch.stack(want).mean(0), atol=1e-6)
        p2, _ = ens.plain(xs[2], s1)  # back to one copy: its part of the ensemble state
        # (a batch of four and a batch of one may round differently in the last bit)
        assert torch.allclose(p2, net(xs[2], net(xs[1], s0)[1])[0], atol=1e-6)
    assert inner.batches == [1, 4, 1]


def test_sparse_run_feeds_the_network_fewer_windows() -> None:
    q = make_sequence(3, SequenceConfig(width=W, height=H, num_windows=12, noise="clean"), "heldout")
    times = q.t_end_us[[3, 7, 11]]
    cfg = E2VRunConfig(network="clean", events_per_window=60, fine_windows=None)
    dense = reconstruct_as_run(q.events, W, H, times, 0.2, cfg)
    fast = reconstruct_as_run(
        q.events, W, H, times, 0.2, dataclasses.replace(cfg, fine_windows=2, far_windows="merge", merge_factor=4)
    )
    assert dense.windows == fast.windows  # progress counts the schedule's windows either way
    assert fast.meta["windows"]["fine_windows"] == 2 and fast.meta["windows"]["merge_factor"] == 4
    assert dense.meta["windows"]["fine_windows"] is None
    assert fast.images.shape == dense.images.shape and np.isfinite(fast.images).all()
    assert not np.array_equal(fast.images, dense.images)
    # the images still follow the scene: both correlate with the dense run's far better than with a shift
    c = [np.corrcoef(fast.images[i].ravel(), dense.images[i].ravel())[0, 1] for i in range(3)]
    assert min(c) > 0.5, c


def test_network_reconstructor_runs_the_network_per_kind(net: FireNet) -> None:
    inner = _Counting(net)
    rec = NetworkReconstructor(FlipEnsemble(inner), W, H, 0)
    steps = list(sparse_steps(iter(_steps(10, {9}, per=40)), 2, "merge", merge_factor=4))
    assert [s.kind for s in steps] == ["coarse", "coarse", "fine", "fine"]
    frames = list(reconstruct_stream(steps, rec))
    assert inner.batches == [1, 1, 4, 4] and len(frames) == 1 and frames[0].window == 9
    inner.batches.clear()
    rec = NetworkReconstructor(FlipEnsemble(inner), W, H, 0)
    frames = list(reconstruct_stream(sparse_steps(iter(_steps(10, {9}, per=40)), 2, "filters"), rec))
    assert inner.batches == [4, 4] and frames[0].window == 9


def test_cli_defaults_are_the_librarys() -> None:
    from asyncevgs.e2v.cli import Run

    lib, cli = E2VRunConfig(), Run.__dataclass_fields__
    for name in ("fine_windows", "far_windows", "merge_factor", "ensemble_windows"):
        assert cli[name].default == getattr(lib, name), name


@pytest.mark.parametrize("n_ens", [0, 1, 2, 5])
def test_the_ensemble_runs_on_the_last_fine_windows_only(n_ens: int) -> None:
    outs = {6, 13}
    got = list(sparse_steps(iter(_steps(14, outs)), 3, "merge", merge_factor=2, ensemble_windows=n_ens))
    k, fine = 0, []
    for s in got:
        if s.kind == "fine":
            fine.append(k)
        k += s.windows
    last = [j for o in sorted(outs) for j in range(o - min(n_ens, 3) + 1, o + 1)]
    assert fine == last
    # the windows before them among the last 3 are single "coarse" steps (unflipped copy, trained size)
    k = 0
    for s in got:
        if any(0 <= o - k < 3 for o in outs) and k not in last:
            assert s.kind == "coarse" and s.windows == 1
        k += s.windows


def test_the_default_schedule_is_recorded_and_the_filter_reads_every_window() -> None:
    q = make_sequence(4, SequenceConfig(width=W, height=H, num_windows=6, noise="clean"), "heldout")
    times = q.t_end_us[[2, 5]]
    for network in ("clean", "general"):
        r = reconstruct_as_run(q.events, W, H, times, 0.2, E2VRunConfig(network=network, events_per_window=60))
        w = r.meta["windows"]
        assert (w["fine_windows"], w["far_windows"], w["merge_factor"]) == (8, "merge", 16)
    hpf = reconstruct_as_run(q.events, W, H, times, 0.2, E2VRunConfig(method="hpf"))
    assert hpf.meta["windows"]["fine_windows"] is None  # the filter reads every event anyway


def test_bf16_inference_follows_fp32_and_is_recorded(monkeypatch) -> None:
    from asyncevgs.e2v import run as e2v_run

    q = make_sequence(5, SequenceConfig(width=W, height=H, num_windows=10, noise="clean"), "heldout")
    times = q.t_end_us[[4, 9]]
    cfg = E2VRunConfig(network="general", events_per_window=60)
    fp32 = reconstruct_as_run(q.events, W, H, times, 0.2, dataclasses.replace(cfg, precision="fp32"))
    bf16 = reconstruct_as_run(q.events, W, H, times, 0.2, dataclasses.replace(cfg, precision="bf16"))
    assert fp32.meta["precision"] == "fp32" and bf16.meta["precision"] == "bf16"
    assert bf16.images.dtype == fp32.images.dtype == np.float32
    assert not np.array_equal(bf16.images, fp32.images)  # bf16 did run
    assert np.abs(bf16.images - fp32.images).max() < 0.03  # ... and follows the float32 images
    # without int8, auto is bf16 only where the CPU computes it natively (with int8: test_int8.py)
    monkeypatch.setattr("asyncevgs.e2v.int8.int8_available", lambda: False)
    for native, want in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr("asyncevgs.sysinfo.has_native_bf16", lambda n=native: n)
        assert e2v_run.resolve_precision("auto") == want
    with pytest.raises(InputError, match="precision"):
        check_config(E2VRunConfig(precision="fp16"))  # type: ignore[arg-type]
