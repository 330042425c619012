"""Shared fixtures: paths of the real recordings in ../shared/data (read-only)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_EVENTS = SHARED / "data" / "real-events"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    try:
        import torch

        has_cuda = torch.cuda.is_available()
    except Exception:
        has_cuda = False
    if not has_cuda:
        skip = pytest.mark.skip(reason="needs a CUDA GPU")
        for item in items:
            if "gpu" in item.keywords:
                item.add_marker(skip)


@pytest.fixture(scope="session")
def real_events_dir() -> Path:
    if not REAL_EVENTS.is_dir():
        pytest.skip(f"real recordings not found at {REAL_EVENTS}")
    return REAL_EVENTS
