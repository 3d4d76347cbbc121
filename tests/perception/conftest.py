"""Fixtures for the perception tests: real photos from the shared data folder, rendered scenarios."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED_DATA = Path(os.environ.get("BUDDYDRONE_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not (SHARED_DATA / "images" / "bus.jpg").is_file():
        pytest.skip(f"shared data not found at {SHARED_DATA} (set BUDDYDRONE_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def bus_image(shared_data):
    image = cv2.imread(str(shared_data / "images" / "bus.jpg"))
    assert image is not None
    return image
