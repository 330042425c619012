"""The project's error types and the small input-validation helpers every module uses.

Validation raises these instead of using ``assert`` (which ``python -O`` strips). The CLI turns an
``AsyncEvGSError`` into a one-line message and a non-zero exit, never a traceback.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any


class AsyncEvGSError(Exception):
    """Base class of every error asyncevgs raises on purpose."""


class InputError(AsyncEvGSError, ValueError):
    """Bad user input: a file that is truncated, corrupt, of the wrong format, or out of range.

    ``path`` names the file and ``offset`` the byte (or record) where the problem was found, when known.
    """

    def __init__(self, message: str, path: str | Path | None = None, offset: int | None = None):
        self.path = None if path is None else str(path)
        self.offset = offset
        where = ""
        if self.path is not None:
            where = f"{self.path}"
            if offset is not None:
                where += f" (byte {offset})"
            where += ": "
        super().__init__(where + message)
        self.reason = message


class ShapeError(AsyncEvGSError, ValueError):
    """A tensor or array argument has the wrong shape or dtype."""


def check_shape(name: str, x: Any, shape: Sequence[int | str | None]) -> dict[str, int]:
    """Check that ``x.shape`` matches ``shape`` and return the sizes bound to named dimensions.

    ``shape`` holds ints (exact), None (any) or strings (named: every use of one name must agree,
    ``"..."`` matches any number of leading dimensions). Raises ShapeError naming ``name``.

    >>> check_shape("means", torch.zeros(5, 3), ("N", 3))
    {'N': 5}
    """
    actual = tuple(getattr(x, "shape", ()))
    spec = list(shape)
    if spec and spec[0] == "...":
        spec = spec[1:]
        if len(actual) < len(spec):
            raise ShapeError(f"{name}: expected shape (..., {_fmt(spec)}), got {actual}")
        actual = actual[len(actual) - len(spec) :]
    if len(actual) != len(spec):
        raise ShapeError(f"{name}: expected shape ({_fmt(spec)}), got {tuple(getattr(x, 'shape', ()))}")
    bound: dict[str, int] = {}
    for want, got in zip(spec, actual):
        if want is None:
            continue
        if isinstance(want, str):
            if bound.setdefault(want, got) != got:
                raise ShapeError(
                    f"{name}: dimension {want} is {got} here but {bound[want]} elsewhere "
                    f"(shape {tuple(getattr(x, 'shape', ()))}, expected ({_fmt(spec)}))"
                )
        elif want != got:
            raise ShapeError(f"{name}: expected shape ({_fmt(spec)}), got {tuple(getattr(x, 'shape', ()))}")
    return bound


def _fmt(spec: Sequence[Any]) -> str:
    return ", ".join("*" if s is None else str(s) for s in spec)
