"""The CLI dispatcher: help, unknown commands, errors as one line with a non-zero exit."""

from __future__ import annotations

import subprocess
import sys

import pytest

from asyncevgs.cli import GROUPS, main


def test_top_level_help_lists_every_group(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for g in GROUPS:
        assert g in out


def test_no_arguments_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage: asyncevgs" in capsys.readouterr().out


def test_unknown_command(capsys):
    assert main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


def test_every_group_has_help():
    for g in GROUPS:
        r = subprocess.run([sys.executable, "-m", "asyncevgs.cli", g, "--help"], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (g, r.stderr[-2000:])
        assert "usage" in r.stdout.lower(), g
        assert "Traceback" not in r.stderr


def test_error_exit_code_without_traceback(tmp_path):
    bad = tmp_path / "x.raw"
    bad.write_bytes(b"% format EVT9\n% end\n")
    r = subprocess.run(
        [sys.executable, "-m", "asyncevgs.cli", "events", "info", str(bad)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 1 and "Traceback" not in r.stderr and "EVT9" in r.stderr


def test_atomic_outputs_get_normal_permissions(tmp_path):
    import os

    from asyncevgs.events import Events, write_events
    from asyncevgs.fileio import write_json

    umask = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"a": 1})
        write_events(tmp_path / "e.h5", Events([1], [1], [1], [1]), 4, 4)
    finally:
        os.umask(umask)
    for name in ("a.json", "e.h5"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    text = capsys.readouterr().out
    return " ".join(text.replace("│", " ").replace("╭", " ").replace("╰", " ").split())  # tyro's boxes, wrapped lines


def test_seed_options_that_do_nothing_say_so_in_help(capsys):
    # commands (or backends) that draw nothing at random still take --seed (one interface); their help says so
    for argv, says in (
        (["e2v", "run"], "--seed INT no randomness is used"),
        (["e2v", "average"], "--seed INT no randomness is used"),
        (["eval"], "--seed INT Unused (evaluation draws nothing at random)"),
        (["poses"], "unused by vggt"),
    ):
        assert says in _help(argv, capsys), argv
    for argv in (["simulate"], ["e2v", "train"], ["train"], ["demo"]):  # these use it
        h = _help(argv, capsys)
        assert "--seed INT" in h and "unused" not in h.lower() and "no randomness" not in h, argv
