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

from .encoders import encode_dat, encode_evt2, encode_evt21, encode_rpg_text, raw_header, random_events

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
        out = {"evt3.raw": (d / "a.raw").read_bytes(), "ours.h5": (d / "a.h5").read_bytes(),
               "a.npz": (d / "a.npz").read_bytes(), "a.zip": (d / "a.zip").read_bytes()}
    out["evt2.raw"] = raw_header("EVT2", W, H) + encode_evt2(_EV.x, _EV.y, _EV.t, _EV.p)
    out["evt21.raw"] = raw_header("EVT21", W, H) + encode_evt21(_EV.x, _EV.y, _EV.t, _EV.p)
    out["a.dat"] = encode_dat(_EV.x, _EV.y, _EV.t, _EV.p, W, H)
    out["a.txt"] = encode_rpg_text(_EV.x, _EV.y, _EV.t, _EV.p, W, H)
    return out


SEEDS = _seed_files()


def _decode(path: Path) -> None:
    try:
        with open_events(path) as r:
            n = sum(len(c) for c in r.chunks(n=97))
            r.triggers()
            r.time_slice(0, 10**7)
        assert n >= 0
    except InputError:
        pass


mutation = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=8)


@pytest.mark.parametrize("name", sorted(SEEDS))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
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
