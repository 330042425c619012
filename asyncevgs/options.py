"""Range checks of the command line's numeric options, run by ``asyncevgs.cli`` before any command works.

Every size and count option is checked in one place, by its name, before the command reads or writes
anything: ``simulate --width -5`` or ``events info --width -4`` stop with one line naming the option
and its value (``InputError``, exit code 1) instead of failing later, or not at all. Options nested in
a dataclass (``poses --estimate.overlap``) are checked by their last name.

Every int or float option of every command must have a rule here (``tests/test_options.py`` walks
them all), so a new option cannot slip through unchecked.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from asyncevgs.errors import InputError

# option name -> (lowest value, whether the lowest value itself is allowed, highest value or None)
_POSITIVE = (0, False, None)
_NON_NEGATIVE = (0, True, None)
_FRACTION = (0, True, 1)

RULES: dict[str, tuple[float, bool, float | None]] = {
    # sizes and counts
    "width": _POSITIVE,
    "height": _POSITIVE,
    "num_frames": _POSITIVE,
    "n_test": _POSITIVE,
    "window_us": _POSITIVE,
    "events_per_window": _POSITIVE,
    "fine_windows": _POSITIVE,  # e2v run (None: every window)
    "e2v_fine_windows": _POSITIVE,  # run
    "merge_factor": _POSITIVE,
    "ensemble_windows": _NON_NEGATIVE,  # 0: the mirror ensemble on no window
    "threads": _POSITIVE,
    "iterations": _POSITIVE,
    "stop_after": _POSITIVE,
    "max_steps": _POSITIVE,
    "overlap": _POSITIVE,
    "rgb_candidates": _POSITIVE,
    "rgb_neighbours": _POSITIVE,
    "min_inliers": _POSITIVE,
    "max_features": _POSITIVE,
    "n_sampled": _POSITIVE,
    "refine_steps": _NON_NEGATIVE,  # 0: no test-pose refinement
    "event_frames": _NON_NEGATIVE,  # run: 0 means twice the RGB frames
    "seed": _NON_NEGATIVE,  # numpy's generators refuse negative seeds
    # durations, rates, scales and thresholds
    "duration": _POSITIVE,
    "fps": _POSITIVE,
    "rgb_scale": _POSITIVE,
    "flow_px": _POSITIVE,
    "contrast": _POSITIVE,
    "evs_gamma": _POSITIVE,  # train: L_evs linearises render ** gamma
    "evs_eps": _POSITIVE,  # train: the offset of L_evs's log
    "reg_e_blur_sigma": _NON_NEGATIVE,  # train: 0 means L_reg-e unblurred
    "hpf_cutoff_hz": _POSITIVE,
    "severity": _NON_NEGATIVE,
    "refine": _NON_NEGATIVE,  # 0: off
    "max_extrapolate_frames": _NON_NEGATIVE,
    "guided_max_error_px": _NON_NEGATIVE,  # 0: off
    "clean_fusion": _FRACTION,
    "balance_prior": _NON_NEGATIVE,  # e2v run: pseudo-events of the polarity balance (0: none)
    # capture: the video's cut (seconds after its first frame) and what it does not say
    "fps_max": _POSITIVE,
    "start": _NON_NEGATIVE,
    "end": _POSITIVE,
    "exposure_s": _POSITIVE,
    "smooth": _NON_NEGATIVE,  # export mp4: 0 means through every camera
    "port": (1, True, 65535),
}


def flag(path: str) -> str:
    """The command-line spelling of a (dotted) field path: ``estimate.min_inliers`` -> ``--estimate.min-inliers``."""
    return "--" + path.replace("_", "-")


def check_number(option: str, value: int | float, low: float, low_allowed: bool, high: float | None = None) -> None:
    """InputError naming ``option`` unless ``value`` is a finite number in its range.

    >>> check_number("--width", -5, 0, False)
    Traceback (most recent call last):
    asyncevgs.errors.InputError: --width must be a positive integer, got -5
    """
    kind = "integer" if isinstance(value, int) else "number"
    if high is not None:
        want = f"in [{low:g}, {high:g}]"
    elif low == 0:
        want = f"a {'non-negative' if low_allowed else 'positive'} {kind}"
    else:
        want = f"{'>=' if low_allowed else '>'} {low:g}"
    ok = math.isfinite(value) and (value >= low if low_allowed else value > low) and (high is None or value <= high)
    if not ok:
        raise InputError(f"{option} must be {want}, got {value!r}")


def check_options(cmd: Any, prefix: str = "") -> None:
    """Check every int / float field of the parsed command ``cmd`` (a dataclass) against ``RULES``.

    Fields set to None (an option left at its default) are not checked; booleans are not numbers here;
    a numeric field without a rule is not checked (the test suite keeps that set empty).
    """
    for f in dataclasses.fields(cmd):
        value = getattr(cmd, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_options(value, f"{prefix}{f.name}.")
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and f.name in RULES:
            check_number(flag(prefix + f.name), value, *RULES[f.name])
