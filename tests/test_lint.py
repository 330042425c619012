"""ruff over the tree, with pyproject.toml's [tool.ruff] settings: lint (pyflakes, import order) and format."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PATHS = ["asyncevgs", "tests", "bench", "scripts"]


def _ruff(*args: str) -> subprocess.CompletedProcess:
    # ruff is in the test extras (scripts/setup installs it); `python -m ruff` runs the venv's binary
    return subprocess.run([sys.executable, "-m", "ruff", *args, *PATHS], cwd=REPO, capture_output=True, text=True, timeout=120)


def test_ruff_check():
    r = _ruff("check", "--no-cache", "--output-format", "concise")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_ruff_format_check():
    r = _ruff("format", "--check", "--no-cache")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
