"""Writers: our HDF5 layout and EVT 3.0 raw round-trip losslessly through our readers."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.errors import InputError
from asyncevgs.events import EventWriter, Events, Triggers, open_events, write_events
from asyncevgs.events.hdf5 import CHUNK

from .encoders import random_events


def _same(a: Events, b: Events) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in "xytp")


@pytest.mark.parametrize("suffix", [".h5", ".raw"])
def test_roundtrip_is_lossless(tmp_path, suffix):
    ev = Events(*random_events(50_000, 1280, 720, seed=1))
    tr = Triggers([ev.t[10], ev.t[20] + 1, ev.t[-1] + 5], [1, 0, 1], [0, 3, 0])
    write_events(tmp_path / f"e{suffix}", ev, 1280, 720, triggers=tr)
    with open_events(tmp_path / f"e{suffix}") as r:
        assert (r.width, r.height) == (1280, 720)
        assert _same(r.load(), ev)
        got = r.triggers()
    assert np.array_equal(got.t, tr.t) and np.array_equal(got.value, tr.value) and np.array_equal(got.id, tr.id)


def test_evt3_keeps_absolute_time_across_24_bit_wraps_and_gaps(tmp_path):
    # 2^24 us = 16.8 s; gaps of 40 s and 3 min with no events at all
    t = np.array([5, 16_777_215, 16_777_216, 56_000_000, 236_000_000, 236_000_001])
    ev = Events(np.arange(6), np.arange(6), t, [1, -1, 1, -1, 1, 1])
    write_events(tmp_path / "w.raw", ev, 16, 16)
    with open_events(tmp_path / "w.raw") as r:
        assert _same(r.load(), ev)


def test_evt3_output_readable_by_the_evt3_package(tmp_path):
    evt3 = pytest.importorskip("evt3")
    ev = Events(*random_events(20_000, 640, 480, seed=2, t0=3_000_000, rate_us=1500.0))  # spans ~30 s: wraps
    write_events(tmp_path / "e.raw", ev, 640, 480)
    ref = evt3.decode_file(str(tmp_path / "e.raw"))
    assert np.array_equal(ref.t.astype(np.int64), ev.t)
    assert np.array_equal(ref.x, ev.x) and np.array_equal(ref.y, ev.y)


@pytest.mark.parametrize("suffix, n, batch", [(".h5", 30_000, 7_000), (".raw", 30_000, 7_000), (".h5", CHUNK + 50_000, 70_000)])
def test_streaming_writer_equals_one_shot(tmp_path, suffix, n, batch):
    # byte for byte, h5 included: the h5 writer buffers and writes whole chunks, so its layout depends
    # only on the events (batches crossing a chunk boundary used to give other bytes, same content)
    ev = Events(*random_events(n, 320, 240, seed=3))
    with EventWriter(tmp_path / f"s{suffix}", 320, 240) as w:
        for i in range(0, len(ev), batch):
            w.append(ev[i : i + batch])
    write_events(tmp_path / f"o{suffix}", ev, 320, 240)
    assert (tmp_path / f"s{suffix}").read_bytes() == (tmp_path / f"o{suffix}").read_bytes()
    with open_events(tmp_path / f"s{suffix}") as r:
        assert _same(r.load(), ev)


def test_h5_time_slice_uses_the_millisecond_index(tmp_path):
    ev = Events(*random_events(200_000, 64, 48, seed=4, rate_us=5.0))  # ~1 s
    write_events(tmp_path / "e.h5", ev, 64, 48)
    import h5py

    with h5py.File(tmp_path / "e.h5") as f:
        ms = f["events/ms_to_idx"][:]
        origin = int(f.attrs["t_origin_us"])
    for k in (0, 1, 100, len(ms) - 2):
        i = int(ms[k])
        assert ev.t[i] >= origin + 1000 * k and (i == 0 or ev.t[i - 1] < origin + 1000 * k)
    with open_events(tmp_path / "e.h5") as r:
        a, b = int(ev.t[0]) + 250_000, int(ev.t[0]) + 250_777
        sl = r.time_slice(a, b)
    m = (ev.t >= a) & (ev.t < b)
    assert np.array_equal(sl.t, ev.t[m]) and len(sl) > 0


def test_writer_refuses_unsorted_and_out_of_sensor_events_and_leaves_no_file(tmp_path):
    ev = Events([1, 2], [1, 1], [10, 5], [1, 1])
    with pytest.raises(InputError, match="time order"):
        write_events(tmp_path / "bad.h5", ev, 8, 8)
    with pytest.raises(InputError, match="outside"):
        write_events(tmp_path / "bad.raw", Events([9], [1], [1], [1]), 8, 8)
    assert list(tmp_path.iterdir()) == []


def test_write_refuses_unknown_suffix(tmp_path):
    with pytest.raises(InputError, match="cannot infer"):
        write_events(tmp_path / "e.csv", Events.empty(), 8, 8)
