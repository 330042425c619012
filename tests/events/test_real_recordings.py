"""The real Prophesee recordings decode to the values their source projects publish."""

from __future__ import annotations

import json

import numpy as np
import pytest

from asyncevgs.cli import main
from asyncevgs.events import open_events

EXPECTED = {
    "evt3_1280x720_trigger.raw": dict(
        format="evt3",
        width=1280,
        height=720,
        count=82469,
        sum_t_us=1222326831810,
        sum_x=42078718,
        sum_y=31656267,
        n_on=41439,
        t_min_us=14224870,
        t_max_us=15476187,
        n_triggers=2,
    ),
    "evt3_640x480_triggers.raw": dict(
        format="evt3",
        width=640,
        height=480,
        count=343474,
        sum_t_us=2851601611994,
        sum_x=116731888,
        sum_y=80879209,
        n_on=125183,
        t_min_us=7139845,
        t_max_us=9218023,
        n_triggers=4157,
    ),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_info_json_reproduces_published_checksums(name, real_events_dir, capsys):
    assert main(["events", "info", str(real_events_dir / name), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for key, value in EXPECTED[name].items():
        assert info[key] == value, key
        if isinstance(value, int):
            assert type(info[key]) is int


def test_triggers_of_the_1280x720_file(real_events_dir):
    with open_events(real_events_dir / "evt3_1280x720_trigger.raw") as r:
        tr = r.triggers()
    assert tr.t.tolist() == [14547491, 14549491]
    assert tr.value.tolist() == [0, 1]


def test_triggers_of_the_640x480_file(real_events_dir):
    with open_events(real_events_dir / "evt3_640x480_triggers.raw") as r:
        ev = r.load()
        tr = r.triggers()
    assert int(np.count_nonzero(ev.p < 0)) == 218291
    assert int((tr.value == 1).sum()) >= 2078 and int((tr.value == 0).sum()) >= 2078
    assert set(tr.id.tolist()) == {6}
    assert int(ev.t.sum()) + int(tr.t.sum()) == 2885601049874


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_agrees_with_the_evt3_package(name, real_events_dir):
    evt3 = pytest.importorskip("evt3")
    ref, ref_tr = evt3.decode_file_with_triggers(str(real_events_dir / name))
    with open_events(real_events_dir / name) as r:
        ev = r.load()
        tr = r.triggers()
    assert np.array_equal(ev.t, ref.t.astype(np.int64))
    assert np.array_equal(ev.x, ref.x) and np.array_equal(ev.y, ref.y)
    assert np.array_equal(ev.p, ref.p.astype(np.int8) * 2 - 1)
    assert np.array_equal(tr.t, np.asarray(ref_tr.timestamp, np.int64))


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_streaming_and_slicing_match_the_whole_load(name, real_events_dir):
    with open_events(real_events_dir / name) as r:
        full = r.load()
        parts = list(r.chunks(n=10_000))
        assert all(len(c) == 10_000 for c in parts[:-1]) and 0 < len(parts[-1]) <= 10_000
        cat = np.concatenate([c.t for c in parts])
        assert np.array_equal(cat, full.t)
        t0 = int(full.t[0])
        windows = list(r.chunks(dt_us=50_000))
        for k, w in enumerate(windows):
            assert len(w) == 0 or (w.t.min() >= t0 + k * 50_000 and w.t.max() < t0 + (k + 1) * 50_000)
        assert sum(len(w) for w in windows) == len(full)
        a, b = t0 + 123_456, t0 + 654_321
        sl = r.time_slice(a, b)
        mask = (full.t >= a) & (full.t < b)
        assert np.array_equal(sl.t, full.t[mask]) and np.array_equal(sl.x, full.x[mask])
