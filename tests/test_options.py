"""Size and count options are checked before any command starts work: one line, exit code 1, nothing written."""

from __future__ import annotations

import dataclasses
import importlib
import typing

import numpy as np
import pytest

from asyncevgs.cli import GROUPS, main
from asyncevgs.errors import InputError
from asyncevgs.events import Events, write_events
from asyncevgs.options import RULES, check_number, check_options


def _command_classes() -> list[type]:
    out = []
    for module_name, _ in GROUPS.values():
        mod = importlib.import_module(module_name)
        if hasattr(mod, "COMMANDS"):
            out += list(mod.COMMANDS.values())
        else:
            members = typing.get_args(mod.COMMAND) or (mod.COMMAND,)
            out += [(typing.get_args(m) or (m,))[0] for m in members]  # Annotated[cls, subcommand] -> cls
    return out


def _numeric_fields(cls: type, prefix: str = "") -> list[str]:
    hints = typing.get_type_hints(cls)
    names = []
    for f in dataclasses.fields(cls):
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory()):
            names += _numeric_fields(type(f.default_factory()), f"{prefix}{f.name}.")
            continue
        parts = set(typing.get_args(hints[f.name])) | {hints[f.name]}
        if parts & {int, float}:
            names.append(prefix + f.name)
    return names


def test_every_numeric_option_of_every_command_has_a_rule():
    classes = _command_classes()
    assert len(classes) >= 10  # events info/convert, scene check, simulate, e2v run/train/average, poses, train, eval, demo
    fields = {f"{c.__module__}.{c.__name__}.{n}" for c in classes for n in _numeric_fields(c)}
    assert "asyncevgs.poses.cli.Poses.estimate.min_inliers" in fields and "asyncevgs.synth.cli.Simulate.width" in fields
    missing = sorted(f for f in fields if f.rsplit(".", 1)[-1] not in RULES)
    assert not missing, f"numeric CLI options without a range rule in asyncevgs/options.py: {missing}"


@pytest.fixture
def event_file(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    write_events(d / "e.h5", Events(np.arange(10) % 8, np.arange(10) % 6, np.arange(10) * 100, np.ones(10)), 8, 6)
    return d / "e.h5"


BAD = [  # (argv with {ev} = an event file, {out} = a path that must stay absent, the option named)
    ("simulate --preset tiny --out {out} --width -5", "--width must be a positive integer, got -5"),
    ("simulate --preset tiny --out {out} --height 0", "--height must be a positive integer, got 0"),
    ("simulate --preset tiny --out {out} --n-test 0", "--n-test must be a positive integer, got 0"),
    ("simulate --preset tiny --out {out} --duration -1", "--duration must be a positive number, got -1.0"),
    ("simulate --preset tiny --out {out} --duration nan", "--duration must be a positive number, got nan"),
    ("simulate --preset tiny --out {out} --severity -2", "--severity must be a non-negative number, got -2.0"),
    ("simulate --preset tiny --out {out} --seed -1", "--seed must be a non-negative integer, got -1"),
    ("events info {ev} --width -4 --height 6", "--width must be a positive integer, got -4"),
    ("events convert {ev} {out} --width 8 --height 0", "--height must be a positive integer, got 0"),
    ("e2v run {ev} --out {out} --method hpf --num-frames 0", "--num-frames must be a positive integer, got 0"),
    ("e2v run {ev} --out {out} --method hpf --window-us -10", "--window-us must be a positive integer, got -10"),
    ("e2v run {ev} --out {out} --method hpf --clean-fusion 1.5", "--clean-fusion must be in [0, 1], got 1.5"),
    ("e2v train --out {out} --preset smoke --iterations 0", "--iterations must be a positive integer, got 0"),
    ("e2v train --out {out} --preset smoke --threads 0", "--threads must be a positive integer, got 0"),
    (
        "poses {ev} --out {out} --backend gt --estimate.max-features 0",
        "--estimate.max-features must be a positive integer, got 0",
    ),
    ("train {ev} --poses {ev} --out {out} --max-steps 0", "--max-steps must be a positive integer, got 0"),
    ("eval {ev} --scene {ev} --refine-steps -1", "--refine-steps must be a non-negative integer, got -1"),
    ("demo --out {out} --preset tiny --max-steps -3", "--max-steps must be a positive integer, got -3"),
]


@pytest.mark.parametrize("argv, message", BAD, ids=[a.split(" --")[0] + " " + m.split()[0] for a, m in BAD])
def test_bad_sizes_and_counts_fail_in_one_line_before_any_work(tmp_path, event_file, capsys, argv, message):
    out = tmp_path / "out"
    before = sorted(tmp_path.rglob("*"))
    assert main(argv.format(ev=event_file, out=out).split()) == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"asyncevgs {argv.split()[0]}: error: {message}"]
    assert not out.exists() and sorted(tmp_path.rglob("*")) == before


def test_range_edges():
    check_number("--refine", 0.0, *RULES["refine"])  # 0 = off is allowed
    check_number("--clean-fusion", 1.0, *RULES["clean_fusion"])
    check_number("--seed", 0, *RULES["seed"])
    for name, value in (("width", 0), ("refine", -1e-9), ("clean_fusion", 1.01), ("fps", float("inf"))):
        with pytest.raises(InputError, match=f"--{name.replace('_', '-')} must be"):
            check_number(f"--{name.replace('_', '-')}", value, *RULES[name])


def test_check_options_walks_nested_dataclasses_and_skips_unset_options():
    from asyncevgs.poses.cli import Poses
    from asyncevgs.poses.estimate import EstimateConfig
    from asyncevgs.synth.cli import Simulate

    check_options(Simulate())  # the defaults (None for width, height, duration, n_test) pass
    with pytest.raises(InputError, match="--estimate.rgb-neighbours must be a positive integer, got -1"):
        check_options(Poses(scene="s", out="o", estimate=EstimateConfig(rgb_neighbours=-1)))


def _all_fields(cls: type, prefix: str = "") -> list[tuple[type, str, str]]:
    """(class, field name, dotted option name) of every option of a command, nested dataclasses included."""
    out = []
    for f in dataclasses.fields(cls):
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory()):
            out += _all_fields(type(f.default_factory()), f"{prefix}{f.name}.")
            continue
        out.append((cls, f.name, prefix + f.name))
    return out


def test_every_option_of_every_command_has_help_text():
    """tyro reads a field's help from its comment or docstring; ``x: T = (\\n value  # comment\\n)``, the shape
    ``ruff format`` gives a long trailing comment, loses it (``e2v run --network`` had no help that way)."""
    from tyro._docstrings import get_field_docstring

    missing = sorted(
        f"{c.__module__}.{c.__name__}.{name}"
        for cmd in _command_classes()
        for c, field, name in _all_fields(cmd)
        if not (get_field_docstring(c, field, ()) or "").strip()
    )
    assert not missing, f"options without help text: {missing}"
