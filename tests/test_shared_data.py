"""Tests that need ../shared skip where it is missing, but fail under CI=true (tests/conftest.py)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


# pytest reports a fixture's pytest.fail as an error of the test (exit code 1)
@pytest.mark.parametrize("ci, outcome", [("true", "1 error"), ("", "1 skipped")])
def test_missing_shared_folder_skips_or_fails_under_ci(tmp_path, ci, outcome):
    repo = tmp_path / "repo"  # a checkout with no ../shared beside it
    (repo / "tests").mkdir(parents=True)
    shutil.copy(Path(__file__).with_name("conftest.py"), repo / "tests" / "conftest.py")
    (repo / "tests" / "test_x.py").write_text(
        "def test_needs_recordings(real_events_dir):\n    assert real_events_dir.is_dir()\n"
    )
    env = {**os.environ, "CI": ci}
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rfs", "tests"],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert outcome in r.stdout, r.stdout[-3000:] + r.stderr[-2000:]
    assert (
        f"real recordings not found at {tmp_path / 'shared' / 'data' / 'real-events'}" in r.stdout
        or f"shared data not found at {tmp_path / 'shared' / 'data'}" in r.stdout
    )
    assert (r.returncode == 1) == (ci == "true")
