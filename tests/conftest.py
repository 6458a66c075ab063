"""Shared test fixtures.

Runs that plan (navigate, tour) keep a roadmap in the user's data directory by default; no
test may touch the real one, so every test sees ``$XDG_DATA_HOME`` in a temporary folder.
"""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _private_data_home(
    tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> Path:
    home = tmp_path_factory.mktemp("xdg-data")
    monkeypatch.setenv("XDG_DATA_HOME", str(home))
    return home
