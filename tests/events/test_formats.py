"""Every readable format decodes what an independent encoder wrote."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from asyncevgs.cli import main
from asyncevgs.events import Events, open_events

from .encoders import encode_dat, encode_evt2, encode_evt21, encode_rpg_text, random_events, raw_header, write_dsec

W, H = 640, 480


def _canon(ev: Events) -> np.ndarray:
    """Events as rows sorted by (t, y, p, x): vectorised formats reorder within a timestamp."""
    o = np.lexsort((ev.x, ev.p, ev.y, ev.t))
    return np.stack([ev.t[o], ev.x[o].astype(np.int64), ev.y[o].astype(np.int64), ev.p[o].astype(np.int64)])


@pytest.fixture
def events() -> Events:
    return Events(*random_events(5_000, W, H, seed=7, t0=123_456))


def test_evt2(tmp_path, events):
    trig = [(int(events.t[100]), 1, 2), (int(events.t[200]), 0, 2)]
    path = tmp_path / "e.raw"
    path.write_bytes(raw_header("EVT2", W, H) + encode_evt2(events.x, events.y, events.t, events.p, trig))
    with open_events(path) as r:
        assert r.format == "evt2" and (r.width, r.height) == (W, H)
        assert np.array_equal(_canon(r.load()), _canon(events))
        tr = r.triggers()
    assert tr.t.tolist() == [t for t, _, _ in trig] and tr.id.tolist() == [2, 2] and tr.value.tolist() == [1, 0]


@pytest.mark.parametrize("legacy", [False, True])
def test_evt21(tmp_path, events, legacy):
    path = tmp_path / "e.raw"
    fmt = "EVT21;endianness=legacy" if legacy else "EVT21"
    path.write_bytes(raw_header(fmt, W, H) + encode_evt21(events.x, events.y, events.t, events.p, legacy))
    with open_events(path) as r:
        assert r.format == ("evt21-legacy" if legacy else "evt21")
        assert np.array_equal(_canon(r.load()), _canon(events))


def test_evt21_legacy_flag_in_separate_header_field(tmp_path, events):
    path = tmp_path / "e.raw"
    path.write_bytes(
        raw_header("EVT21", W, H, "% endianness legacy") + encode_evt21(events.x, events.y, events.t, events.p, True)
    )
    with open_events(path) as r:
        assert r.format == "evt21-legacy" and np.array_equal(_canon(r.load()), _canon(events))


def test_dat(tmp_path, events):
    path = tmp_path / "e.dat"
    path.write_bytes(encode_dat(events.x, events.y, events.t, events.p, W, H))
    with open_events(path) as r:
        assert r.format == "dat" and r.count == len(events) and (r.width, r.height) == (W, H)
        assert np.array_equal(_canon(r.load()), _canon(events))


@pytest.mark.parametrize("seconds", [True, False])
def test_rpg_text_and_zip(tmp_path, events, seconds):
    data = encode_rpg_text(events.x, events.y, events.t, events.p, W, H, seconds)
    (tmp_path / "e.txt").write_bytes(data)
    with zipfile.ZipFile(tmp_path / "e.zip", "w") as z:
        z.writestr("events.txt", data)
    for name in ("e.txt", "e.zip"):
        with open_events(tmp_path / name) as r:
            assert (r.width, r.height) == (W, H)
            assert np.array_equal(_canon(r.load()), _canon(events))


def test_npz(tmp_path, events):
    np.savez(tmp_path / "e.npz", x=events.x, y=events.y, t=events.t, p=(events.p > 0).astype(np.uint8), width=W, height=H)
    with open_events(tmp_path / "e.npz") as r:
        assert (r.width, r.height) == (W, H) and np.array_equal(_canon(r.load()), _canon(events))


@pytest.fixture
def dsec_file(tmp_path, events):
    pytest.importorskip("h5py")
    return write_dsec(tmp_path / "events.h5", events.x, events.y, events.t, events.p, t_offset=DSEC_T_OFFSET)


DSEC_T_OFFSET = 100_000  # the fixture's first event is at 123_456 us: stored times start at 23 ms, not 0


def test_dsec_h5(dsec_file, events):
    with open_events(dsec_file) as r:
        assert r.format == "dsec-h5" and (r.width, r.height) == (640, 480)
        assert np.array_equal(_canon(r.load()), _canon(events))


def test_dsec_time_slice_seeks_by_ms_to_idx_and_matches_brute_force(dsec_file, events):
    t0, t_end = int(events.t[0]), int(events.t[-1])
    windows = [
        (0, t0),
        (DSEC_T_OFFSET, t0 + 1),
        (t0, t0 + 1000),
        (t0 + 4_321, t0 + 4_322),
        (t0 + 2_999, t0 + 7_001),
        (DSEC_T_OFFSET + 10_000, DSEC_T_OFFSET + 11_000),
        (t_end - 1500, t_end),
        (t_end, t_end + 1),
        (0, 10**9),
    ]
    with open_events(dsec_file) as r:
        for a, b in windows:
            want = events[(events.t >= a) & (events.t < b)]
            got = r.time_slice(a, b)
            assert np.array_equal(_canon(got), _canon(want)), (a, b, len(got), len(want))
    assert sum(len(events[(events.t >= a) & (events.t < b)]) > 0 for a, b in windows[:-1]) >= 5  # not all empty


def test_aedat4(tmp_path, events):
    dv = pytest.importorskip("dv_processing")
    w = dv.io.MonoCameraWriter(str(tmp_path / "e.aedat4"), dv.io.MonoCameraWriter.EventOnlyConfig("test", (W, H)))
    store = dv.EventStore()
    for x, y, t, p in zip(events.x, events.y, events.t, events.p):
        store.push_back(int(t), int(x), int(y), bool(p > 0))
    w.writeEvents(store)
    del w
    with open_events(tmp_path / "e.aedat4") as r:
        assert r.format == "aedat4" and (r.width, r.height) == (W, H)
        assert np.array_equal(_canon(r.load()), _canon(events))


@pytest.mark.parametrize(
    "plugin, size",
    [("hal_plugin_gen3_fx3", (640, 480)), ("hal_plugin_gen41_evk3", (1280, 720)), ("hal_plugin_imx636_evk4", (1280, 720))],
)
def test_old_header_size_from_plugin_name(tmp_path, events, plugin, size):
    path = tmp_path / "old.raw"
    path.write_bytes(f"% evt 2.0\n% plugin_name {plugin}\n% end\n".encode() + encode_evt2(events.x, events.y, events.t, events.p))
    with open_events(path) as r:
        assert r.format == "evt2" and (r.width, r.height) == size


def test_old_header_without_size_needs_width_height(tmp_path, events, capsys):
    path = tmp_path / "old.raw"
    path.write_bytes(b"% evt 2.0\n% end\n" + encode_evt2(events.x, events.y, events.t, events.p))
    with open_events(path) as r:
        assert r.width is None
    assert main(["events", "info", str(path)]) == 0
    assert "unknown" in capsys.readouterr().out
    assert main(["events", "info", str(path), "--width", "640", "--height", "480", "--json"]) == 0
    assert '"width": 640' in capsys.readouterr().out


@pytest.mark.parametrize("src_fmt", ["evt2", "dat", "txt"])
@pytest.mark.parametrize("dst", ["out.h5", "out.raw"])
def test_convert_between_formats(tmp_path, events, src_fmt, dst, capsys):
    if src_fmt == "evt2":
        src = tmp_path / "in.raw"
        src.write_bytes(
            raw_header("EVT2", W, H) + encode_evt2(events.x, events.y, events.t, events.p, [(int(events.t[5]), 1, 1)])
        )
    elif src_fmt == "dat":
        src = tmp_path / "in.dat"
        src.write_bytes(encode_dat(events.x, events.y, events.t, events.p, W, H))
    else:
        src = tmp_path / "in.txt"
        src.write_bytes(encode_rpg_text(events.x, events.y, events.t, events.p, W, H))
    assert main(["events", "convert", str(src), str(tmp_path / dst)]) == 0
    with open_events(src) as a, open_events(tmp_path / dst) as b:
        assert np.array_equal(_canon(a.load()), _canon(b.load()))
        assert np.array_equal(a.triggers().t, b.triggers().t)
    assert main(["events", "convert", str(src), str(tmp_path / dst)]) == 1  # exists, no --overwrite
    assert "exists" in capsys.readouterr().err
