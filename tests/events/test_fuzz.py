"""Fuzz every reader with mutated and truncated files: each input decodes or raises InputError."""

from __future__ import annotations

import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from asyncevgs.errors import InputError
from asyncevgs.events import Events, Triggers, open_events, write_events

from .encoders import encode_dat, encode_evt2, encode_evt21, encode_rpg_text, random_events, raw_header

W, H = 64, 48
_EV = Events(*random_events(300, W, H, seed=21))


def _seed_files() -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        write_events(d / "a.raw", _EV, W, H, triggers=Triggers([_EV.t[3]], [1], [0]))
        write_events(d / "a.h5", _EV, W, H)
        np.savez(d / "a.npz", x=_EV.x, y=_EV.y, t=_EV.t, p=_EV.p)
        with zipfile.ZipFile(d / "a.zip", "w") as z:
            z.writestr("e.txt", encode_rpg_text(_EV.x, _EV.y, _EV.t, _EV.p, W, H))
        out = {
            "evt3.raw": (d / "a.raw").read_bytes(),
            "ours.h5": (d / "a.h5").read_bytes(),
            "a.npz": (d / "a.npz").read_bytes(),
            "a.zip": (d / "a.zip").read_bytes(),
        }
    out["evt2.raw"] = raw_header("EVT2", W, H) + encode_evt2(_EV.x, _EV.y, _EV.t, _EV.p)
    out["evt21.raw"] = raw_header("EVT21", W, H) + encode_evt21(_EV.x, _EV.y, _EV.t, _EV.p)
    out["a.dat"] = encode_dat(_EV.x, _EV.y, _EV.t, _EV.p, W, H)
    out["a.txt"] = encode_rpg_text(_EV.x, _EV.y, _EV.t, _EV.p, W, H)
    return out


SEEDS = _seed_files()


T0, T1 = int(_EV.t[100]), int(_EV.t[200])  # a time slice inside the stream


def _canon(ev: Events) -> np.ndarray:
    """Events as rows sorted by (t, y, p, x): vectorised formats reorder within a timestamp."""
    o = np.lexsort((ev.x, ev.p, ev.y, ev.t))
    return np.stack([ev.t[o], ev.x[o].astype(np.int64), ev.y[o].astype(np.int64), ev.p[o].astype(np.int64)])


def _decode(path: Path) -> tuple[Events, Triggers] | None:
    """The whole stream and its triggers, decoded as the stages do; None where the reader refuses the
    file with an InputError (any other exception fails the test). What decodes must keep the readers'
    promises: sorted, inside the sensor, p in {-1, +1}, count chunks of the asked size, and a time
    slice equal to the brute-force selection from the full stream."""
    try:
        with open_events(path) as r:
            chunks = list(r.chunks(n=97))
            triggers = r.triggers()
            sl = r.time_slice(T0, T1)
            w, h = r.width, r.height
    except InputError:
        return None
    ev = Events.concatenate(chunks)
    assert all(len(c) == 97 for c in chunks[:-1]) and all(len(c) > 0 for c in chunks)
    assert np.all(np.diff(ev.t) >= 0) and np.isin(ev.p, (-1, 1)).all()
    if w is not None and len(ev):
        assert int(ev.x.max()) < w and int(ev.y.max()) < h
    assert np.array_equal(_canon(sl), _canon(ev[(ev.t >= T0) & (ev.t < T1)]))
    return ev, triggers


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_unmutated_seed_files_decode_fully_and_match_the_source(tmp_path, name):
    # the mutation tests below accept an InputError as a pass: this is what keeps a reader that
    # refuses everything (or drops events) from passing them
    path = tmp_path / name
    path.write_bytes(SEEDS[name])
    got = _decode(path)
    assert got is not None, f"the unmutated {name} was refused"
    ev, triggers = got
    assert np.array_equal(_canon(ev), _canon(_EV))
    if name == "evt3.raw":
        assert triggers.t.tolist() == [int(_EV.t[3])] and triggers.value.tolist() == [1]


mutation = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=8)


# derandomize: the same 40 mutants in every run. Random ones made CI flaky: the HDF5 C library
# itself crashes (SIGSEGV) or hangs on some corrupted h5 files, a limit of libhdf5 that no reader
# above it can catch (e.g. flips [(2072, 118), (60521, 204), (301, 167)] hang h5py's open).
@pytest.mark.parametrize("name", sorted(SEEDS))
@settings(
    max_examples=40, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(flips=mutation, cut=st.one_of(st.none(), st.integers(0, 10**6)))
def test_mutated_files_decode_or_raise_input_error(tmp_path, name, flips, cut):
    data = bytearray(SEEDS[name])
    for pos, val in flips:
        data[pos % len(data)] = val
    if cut is not None:
        data = data[: cut % (len(data) + 1)]
    path = tmp_path / name
    path.write_bytes(bytes(data))
    _decode(path)


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_every_truncation_point_of_small_files(tmp_path, name):
    data = SEEDS[name]
    step = max(1, len(data) // 60)
    for cut in range(0, len(data), step):
        path = tmp_path / name
        path.write_bytes(data[:cut])
        _decode(path)


def test_real_recording_mutations(tmp_path, real_events_dir):
    src = (real_events_dir / "evt3_1280x720_trigger.raw").read_bytes()
    rng = np.random.default_rng(0)
    for i in range(30):
        b = bytearray(src)
        for j in rng.integers(60, len(b), 20):
            b[j] = int(rng.integers(0, 256))
        if i % 3 == 0:
            b = b[: int(rng.integers(0, len(b)))]
        path = tmp_path / "m.raw"
        path.write_bytes(bytes(b))
        _decode(path)
