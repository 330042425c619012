"""Bad input: a clear InputError naming the file (and byte offset where known), never a traceback."""

from __future__ import annotations

import numpy as np
import pytest

from asyncevgs.cli import main
from asyncevgs.errors import InputError
from asyncevgs.events import Events, open_events, write_events

from .encoders import encode_evt2, random_events, raw_header


def _evt3_file(tmp_path, n=2_000):
    ev = Events(*random_events(n, 64, 48, seed=11))
    write_events(tmp_path / "ok.raw", ev, 64, 48)
    return tmp_path / "ok.raw", ev


def test_truncated_evt3_names_file_and_offset(tmp_path):
    path, _ = _evt3_file(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[:-1])
    with pytest.raises(InputError) as e:
        open_events(path).load()
    assert e.value.path == str(path) and e.value.offset == len(data) - 2 and "truncated" in str(e.value)


def test_reserved_word_type_reports_byte_offset(tmp_path):
    path, _ = _evt3_file(tmp_path)
    data = bytearray(path.read_bytes())
    hdr = data.index(b"% end\n") + 6
    pos = hdr + 2 * 40
    data[pos : pos + 2] = (0x9000).to_bytes(2, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="reserved type 0x9") as e:
        open_events(path).load()
    assert e.value.offset == pos


def test_decreasing_timestamps_say_where_and_convert_sort_repairs(tmp_path, capsys):
    x, y, t, p = random_events(1_000, 64, 48, seed=12)
    t = t.copy()
    t[500] = t[10]  # one event far back in time
    path = tmp_path / "e.raw"
    path.write_bytes(raw_header("EVT2", 64, 48) + encode_evt2(x, y, np.sort(t), p)[:0] + _evt2_unsorted(x, y, t, p))
    with pytest.raises(InputError, match="decrease at event 500") as e:
        open_events(path).load()
    assert "--sort" in str(e.value)
    assert main(["events", "info", str(path)]) == 1
    err = capsys.readouterr().err
    assert "decrease" in err and str(path) in err and "Traceback" not in err
    assert main(["events", "convert", str(path), str(tmp_path / "fixed.h5"), "--sort"]) == 0
    with open_events(tmp_path / "fixed.h5") as r:
        ev = r.load()
    assert np.array_equal(ev.t, np.sort(t)) and len(ev) == 1_000


def _evt2_unsorted(x, y, t, p) -> bytes:
    """EVT 2.0 words in the given (unsorted) order, a TIME_HIGH before every event."""
    words = []
    for xi, yi, ti, pi in zip(x, y, t, p):
        words += [(0x8 << 28) | (int(ti) >> 6), ((1 if pi > 0 else 0) << 28) | ((int(ti) & 63) << 22) | (int(xi) << 11) | int(yi)]
    return np.array(words, "<u4").tobytes()


def test_coordinates_outside_the_sensor(tmp_path):
    x, y, t, p = random_events(100, 64, 48, seed=13)
    path = tmp_path / "e.raw"
    path.write_bytes(raw_header("EVT2", 32, 48) + encode_evt2(x, y, t, p))
    with pytest.raises(InputError, match="outside the 32x48 sensor"):
        open_events(path).load()


@pytest.mark.parametrize("suffix", [".raw", ".dat", ".h5", ".txt", ".npz", ".aedat4"])
def test_empty_files(tmp_path, suffix):
    path = tmp_path / f"e{suffix}"
    path.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        open_events(path).load()


def test_unknown_encoding_is_refused(tmp_path):
    path = tmp_path / "e.raw"
    path.write_bytes(b"% format HISTO3D;height=480;width=640\n% end\n" + b"\0" * 64)
    with pytest.raises(InputError, match="unsupported event encoding 'HISTO3D'"):
        open_events(path)


def test_header_format_and_geometry_disagree(tmp_path):
    path = tmp_path / "e.raw"
    path.write_bytes(b"% format EVT3;height=480;width=640\n% geometry 1280x720\n% end\n")
    with pytest.raises(InputError, match="disagrees"):
        open_events(path)


def test_unknown_suffix_and_missing_file(tmp_path):
    (tmp_path / "e.csv").write_text("1 2 3 4\n")
    with pytest.raises(InputError, match="unknown event file type"):
        open_events(tmp_path / "e.csv")
    with pytest.raises(InputError, match="no such file"):
        open_events(tmp_path / "missing.raw")


def test_garbage_hdf5_and_text(tmp_path):
    (tmp_path / "e.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\xff" * 100)
    with pytest.raises(InputError, match="HDF5"):
        open_events(tmp_path / "e.h5")
    (tmp_path / "e.txt").write_text("640 480\n0.1 1 2 1\n0.2 x 3 0\n")
    with pytest.raises(InputError, match="line 3"):
        open_events(tmp_path / "e.txt").load()


def test_cli_error_is_one_line_with_exit_code(tmp_path, capsys):
    path, _ = _evt3_file(tmp_path)
    path.write_bytes(path.read_bytes()[:-1])
    assert main(["events", "info", str(path), "--json"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("asyncevgs events: error:") and "truncated" in err[0]


def test_failed_convert_leaves_no_partial_output(tmp_path):
    x, y, t, p = random_events(100, 64, 48, seed=14)
    bad = tmp_path / "bad.raw"
    bad.write_bytes(raw_header("EVT2", 32, 48) + encode_evt2(x, y, t, p))  # x outside
    assert main(["events", "convert", str(bad), str(tmp_path / "out.h5")]) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.raw"]
