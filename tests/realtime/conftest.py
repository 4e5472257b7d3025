"""The real-time flights' shared compile cache."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def flight_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One compile cache for every real-time flight of the session, empty at its start: a
    configuration is compiled once, before the first take-off that needs it (never inside a flight's
    loop), and the flights after it load it."""
    return tmp_path_factory.mktemp("flight-cache")
